"""docs/paper_reproduction.md rendered from the ``summary.json`` of ``cmsr paper``.

Every number on the page comes from the summary (or is the paper's printed value in
:data:`paper.PAPER`); each verdict is computed from them by the rule stated next to it, so a new
run cannot leave a stale figure or a verdict its numbers no longer support.  ``render`` is a pure
function of the summary; ``tests/test_docs_generated.py`` checks that the committed page is the
rendering of the committed summary.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from . import paper

PRINTED_WINDOW_120MPA_F1 = (0.165, 0.175)  # Hz: the values that the paper's "0.17 Hz" can stand for
NEAR_50MPA = 0.1  # relative: "near 50 MPa" read as within 10 %
PAPER_AMPLITUDE_TOL = 0.05  # relative: a scaled linear amplitude within 5 % of the paper's 8.8 mm
SUPERHARMONIC_BAND = 0.1  # relative: 3 f1 of the arms this close to the array f1 is "near the 3:1 resonance"


def near_superharmonic(freqs: Mapping) -> bool:
    """Whether 3 x the arms' f1 lies within :data:`SUPERHARMONIC_BAND` of the free-base array f1
    (the 3:1 resonance that a linear analysis cannot see)."""
    f_array = freqs["arrays_free_base"][0]
    return abs(3 * freqs["arms"][0] - f_array) <= SUPERHARMONIC_BAND * f_array


def figure_title(stem: str) -> str:
    """The paper's figure number of a figure file: ``fig09_case_a_base`` -> ``Fig. 9``."""
    return f"Fig. {int(stem[3:5])}"


def printed(x: float) -> float:
    """``x`` as the paper prints frequencies: two decimals."""
    return round(float(x), 2)


def _hz(values) -> str:
    return ", ".join(f"{v:.4f}" for v in values) + " Hz"


def _paper_hz(values) -> str:
    return ", ".join(f"{v:.2f}" for v in values) + " Hz"


def _frequency_verdict(ours, paper_values) -> str:
    hits = [printed(o) == p for o, p in zip(ours, paper_values, strict=True)]
    if all(hits):
        return "reproduced"
    return "; ".join(f"f{k + 1} {'reproduced' if h else '**not**'}" for k, h in enumerate(hits))


def crossing_modulus(sweep: list[Mapping], freqs: Mapping, target_hz: float) -> float:
    """Modulus (MPa) at which the arms' f2 equals ``target_hz``: linear interpolation of f2² in E
    over the sweep (exact where f2 scales with sqrt(E))."""
    E = np.array([p["E_MPa"] for p in sweep])
    f2 = np.array([freqs[_mpa(e)]["arms"][1] for e in E])
    return float(np.interp(target_hz**2, f2**2, E))


def _mpa(E_MPa: float) -> str:
    """The summary's key of a modulus in MPa."""
    return f"{E_MPa:g}MPa"


def _e(x: float) -> str:
    """A small length in m, in scientific notation."""
    return f"{x:.1e}"


def render(s: Mapping) -> str:
    P = paper.PAPER
    fz = s["frequencies_hz"]
    f45, f120, f50 = fz["45MPa"], fz["120MPa"], s["frequencies_hz_45MPa_50N"]
    amp, en, sweep = s["edge_amplitude_mm"], s["energy"], s["sweep"]
    tc, motion, xs = s["tension_case"], s["motion"], s["excitation_scaling_mm"]
    dom, routing = s["dominant_frequency_hz"], s["routing_radius_sweep"]
    nl45, lin45 = amp["45MPa"]["nonlinear"], amp["45MPa"]["linear"]
    nl120, lin120 = amp["120MPa"]["nonlinear"], amp["120MPa"]["linear"]
    paper45, paper120 = P["edge_amplitude_mm_45MPa"], P["edge_amplitude_mm_120MPa"]
    scaled120 = lin120 * paper45 / lin45  # the linear 120 MPa amplitude with 45 MPa scaled to the paper's
    scaled_ok = abs(scaled120 - paper120) <= PAPER_AMPLITUDE_TOL * paper120
    ratio_paper, ratio_lin, ratio_nl = paper45 / paper120, lin45 / lin120, nl45 / nl120
    lin_peak = max(sweep, key=lambda p: p["amplitude_linear_mm"])
    near3 = [p for p in sweep if near_superharmonic(fz[_mpa(p["E_MPa"])])]
    nl_peak = max((p for p in sweep if p not in near3), key=lambda p: p["amplitude_mm"])
    near3_text = ", ".join(f"{p['E_MPa']:g}" for p in near3) + " MPa"
    interior = sweep[0] is not lin_peak and sweep[-1] is not lin_peak
    e_clamped = crossing_modulus(sweep, fz, f45["arrays_clamped"][0])
    e_free = crossing_modulus(sweep, fz, f45["arrays_free_base"][0])
    near50 = abs(e_clamped - 50.0) <= NEAR_50MPA * 50.0 and abs(e_free - 50.0) <= NEAR_50MPA * 50.0
    share45, share120 = en["45MPa"]["array_share_max_percent"], en["120MPa"]["array_share_max_percent"]
    decreasing = all(en[k]["total_final_J"] < en[k]["total_initial_J"] for k in ("45MPa", "120MPa"))
    base_share = en["45MPa"]["base_max_J"] / en["45MPa"]["total_initial_J"]
    exchange = base_share > 0.5 and share45 < 10.0
    a, b = motion["case a"], motion["case b"]
    tol = tc["amplitude_mm_by_newton_tolerance"]
    a50, a0 = tc["50 N"]["amplitude_mm"], tc["0 N"]["amplitude_mm"]
    f1_120 = f120["arms"][0]
    window3 = [3 * f for f in PRINTED_WINDOW_120MPA_F1]
    q45, q120, scale = xs["45MPa"], xs["120MPa"], xs["scale"]
    cubic = nl120 * scale**3
    radii = [r["radius_mm"] for r in routing]
    bends = [r["module1_bend_deg"] for r in routing]
    f1s = [r["arm_hz"][0] for r in routing]
    f2s = [r["arm_hz"][1] for r in routing]
    lower = f50["arms"][0] < f45["arms"][0]
    n_runs = len(s["timings_s"])
    run_minutes = sum(s["timings_s"].values()) / 60.0
    sens = [min(tol.values()), max(tol.values())]

    others = [p for p in sweep if p["E_MPa"] >= 80.0 and p["E_MPa"] != 120.0]  # the resonance's neighbours
    sharp = "; ".join(f"{p['amplitude_mm']:.1f} mm at {p['E_MPa']:g} MPa "
                      f"(3 f1 = {3 * fz[_mpa(p['E_MPa'])]['arms'][0]:.3f} Hz)" for p in others)

    def yes(ok: bool, no: str = "**not reproduced**") -> str:
        return "reproduced" if ok else no

    tension_note = (f" (the tension {'lowers' if lower else 'raises'} f1 from {f45['arms'][0]:.4f} Hz; "
                    "the paper raises it)")
    rows = [
        ("arrays, first two symmetric bending frequencies (clamped plate)", _paper_hz(P["arrays_clamped_hz"]),
         _hz(f45["arrays_clamped"]), _frequency_verdict(f45["arrays_clamped"], P["arrays_clamped_hz"])),
        ("arms, 45 MPa, first two symmetric bending (free base, arrays rigid)", _paper_hz(P["arms_hz_45MPa"]),
         _hz(f45["arms"]), _frequency_verdict(f45["arms"], P["arms_hz_45MPa"])),
        ("arms, 120 MPa", _paper_hz(P["arms_hz_120MPa"]), _hz(f120["arms"]),
         _frequency_verdict(f120["arms"], P["arms_hz_120MPa"])),
        ("arms, 45 MPa, 50 N cable tension, at the bent equilibrium", _paper_hz(P["arms_hz_45MPa_50N"]),
         _hz(f50["arms"]), _frequency_verdict(f50["arms"], P["arms_hz_45MPa_50N"]) + tension_note),
        ('"f2 of the arms close to f1 of the arrays near 50 MPa" (Table 4)', "near 50 MPa",
         f"f2 = {f45['arrays_clamped'][0]:.4f} Hz (clamped array) at {e_clamped:.1f} MPa, "
         f"{f45['arrays_free_base'][0]:.4f} Hz (free-base array) at {e_free:.1f} MPa",
         f"{yes(near50)} (both within {100 * NEAR_50MPA:.0f} % of 50 MPa)"),
        ("edge amplitude, 45 MPa (Fig. 14a)", f"{paper45:.1f} mm", f"{nl45:.1f} mm (calibrated)", "by construction"),
        ("edge amplitude, 120 MPa (Fig. 14b)", f"{paper120:.1f} mm",
         f"**{nl120:.1f} mm** nonlinear; {lin120:.2f} mm linear (all modes, same excitation); "
         f"**{scaled120:.2f} mm** linear with the excitation scaled to {paper45:.1f} mm at 45 MPa",
         f"linear {yes(scaled_ok, '**not reproduced**')} (within {100 * PAPER_AMPLITUDE_TOL:.0f} %), nonlinear "
         f"{yes(abs(nl120 - paper120) <= PAPER_AMPLITUDE_TOL * paper120, '**not**')}: see below"),
        ("ratio of the two amplitudes", f"{ratio_paper:.1f}", f"{ratio_lin:.2f} linear; {ratio_nl:.2f} nonlinear",
         f"linear {yes(abs(ratio_lin - ratio_paper) <= PAPER_AMPLITUDE_TOL * ratio_paper, '**not**')}"),
        ("arrays' largest share of the total energy (Fig. 16)", '"increases significantly at 45 MPa"',
         f"{share45:.1f} % at 45 MPa, {share120:.1f} % at 120 MPa",
         yes(share45 > share120, "**not reproduced** (follows the 120 MPa amplitude)")),
        ("total energy (Fig. 15)", '"slightly decreases" (array damping)',
         f"{en['45MPa']['total_initial_J']:.2f} J -> {en['45MPa']['total_final_J']:.2f} J (45 MPa), "
         f"-> {en['120MPa']['total_final_J']:.2f} J (120 MPa)", yes(decreasing)),
        ("energy mainly exchanged between arms and base (Fig. 15)", "yes",
         f"base up to {en['45MPa']['base_max_J']:.1f} J of {en['45MPa']['total_initial_J']:.1f} J, "
         f"arrays at most {share45:.1f} % (45 MPa)",
         f"{yes(exchange)} (base above half the energy, arrays below 10 %)"),
        ("Fig. 18: amplitude rises, then falls as the arm f2 passes the array f1", "yes",
         f"linear: {sweep[0]['amplitude_linear_mm']:.1f} -> {lin_peak['amplitude_linear_mm']:.1f} mm "
         f"(f2 = {lin_peak['arm_f2_hz']:.3f} Hz, {lin_peak['E_MPa']:g} MPa) -> "
         f"{sweep[-1]['amplitude_linear_mm']:.1f} mm; nonlinear: peak {nl_peak['amplitude_mm']:.1f} mm at "
         f"{nl_peak['E_MPa']:g} MPa away from the 3:1 resonance, {nl120:.1f} mm at 120 MPa near it",
         f"linear {yes(interior, '**not**')} (peak inside the sweep); nonlinear: see below"),
        ("Fig. 19: beating under 50 N, different from Fig. 14(a)", "yes",
         f"{a50:.1f} mm ({sens[0]:.1f}-{sens[1]:.1f} mm across Newton tolerances "
         f"{', '.join(sorted(tol, key=float))}: this 100 s beating run is that sensitive), 0 N: {a0:.1f} mm",
         "reproduced (qualitatively; the paper prints no amplitude)" if abs(a50 - a0) > sens[1] - sens[0]
         else "**not distinguishable** from the 0 N run"),
        ("case (a): base centroid moves along +z, base rotates continuously with pauses (Fig. 9)", "yes",
         f"z: 0 -> {a['base_z_final_m']:.2f} m in {s['window_s']:g} s; pitch about y up to "
         f"{a['base_pitch_max_deg']:.0f} degrees",
         f"{yes(a['base_z_final_m'] > 0 and a['base_pitch_max_deg'] > 360)} (more than a full turn)"),
        ("case (a): both arms move identically (Fig. 10)", "yes",
         f"tip 2 = tip 1 mirrored in y to {_e(a['tips_mirror_error_m'])} m",
         yes(a["tips_mirror_error_m"] < 1e-6, "**not**")),
        ("case (b): base moves along +x, rotates slowly about x, arms move oppositely (Figs. 12, 13)", "yes",
         f"x: 0 -> {b['base_x_final_m']:+.3f} m, \\|z\\| at most {_e(b['base_z_max_abs_m'])} m; rotation about x "
         f"up to {b['base_roll_max_deg']:.0f} degrees; tips mirror each other to {_e(b['tips_mirror_error_m'])} m",
         yes(b["base_x_final_m"] > 0 and b["tips_mirror_error_m"] < 1e-6, "**not**")),
    ]
    table = "".join(f"| {' | '.join(r)} |\n" for r in rows)
    choices = "".join(f"| {' | '.join(r)} |\n" for r in [
        ("plate mesh / array modes",
         f"{s['array_mesh'][0]} x {s['array_mesh'][1]} ACM elements, {s['array_modes']} modes per array",
         f"converged clamped frequencies ({_hz(f45['arrays_clamped'])})"),
        ("cable routing radius", f"{1e3 * s['routing_radius_m']:g} mm",
         f"the 50 N case's second arm frequency {P['arms_hz_45MPa_50N'][1]:.2f} Hz (Fig. 19)"),
        ("case (a) initial tip velocity",
         f"{s['initial_tip_velocity'][2]:g} m/s along z, linear in arc length (both arms; case (b): opposite signs)",
         f"the {paper45:.1f} mm edge amplitude of Fig. 14(a)")])

    out = [f"""# The paper's results, reproduced

<!-- Generated by `cmsr paper docs/figures --cache DIR --report docs/paper_reproduction.md` from
docs/figures/summary.json; do not edit by hand. -->

Yang, Peng, Zhang & Wu, *Dynamic modeling and beating phenomenon analysis of space robots with
continuum manipulators*, Chin. J. Aeronaut. 35(9), 2022, Sec. 5.  Every figure and number on
this page comes from `docs/figures/summary.json`, written by
`cmsr paper docs/figures --cache DIR --report docs/paper_reproduction.md`
(`cmsr_fmu/studies/paper.py`; the page itself is rendered by `cmsr_fmu/studies/paper_report.py`)
from `models/paper_case.toml`, run on {s.get("date", "an unrecorded date")}
({s.get("host", "machine not recorded")}).  Its {n_runs} simulations of {s["window_s"]:g} s took
{run_minutes:.0f} minutes on one core in all (each run's own wall time, kept with its cached
result).  The figures are in [figures/](figures/), each with a CSV of exactly the curves it shows.

## What is taken from where

The paper's parameter tables are lost.  `models/paper_case.toml` uses the parameter set of
[paper_case.md](paper_case.md) (found by an independent linear model to reproduce the printed
frequencies) and chooses three things the paper does not print, each marked `[chosen]` in the
model file:

| choice | value | chosen to reproduce |
|---|---|---|
{choices}
The 50 N case puts {s["tension_50N"]["tension_N"]:g} N on the +z cable of module 1 of each arm
(mirror-symmetric, both arms bend toward +z) and starts from the static equilibrium under it.
Amplitudes are max |`array[1].edge.middle`| over 0-{s["window_s"]:g} s.  "Reproduced" for a
frequency means that ours, rounded to the paper's two decimals, is the printed value.

## Number by number

| quantity | paper | ours | |
|---|---|---|---|
{table}
## Table 4: frequencies versus the backbone modulus

From [figures/table4.md](figures/table4.md) (arms: free-floating base, arrays held rigid;
arrays: clamped plates).  Frequencies scale with sqrt(E) as the paper's two cases require.

| E (MPa) | arm f1 (Hz) | arm f2 (Hz) | array f1 (Hz) | array f2 (Hz) |
|---|---|---|---|---|
"""]
    for p in sweep:
        f = fz[_mpa(p["E_MPa"])]
        out.append(f"| {p['E_MPa']:g} | {f['arms'][0]:.4f} | {f['arms'][1]:.4f} | {f['arrays_clamped'][0]:.4f} "
                   f"| {f['arrays_clamped'][1]:.4f} |\n")
    nl_at_lin_peak = lin_peak["amplitude_mm"]
    out.append(f"""
## Where we differ, and why

**The 120 MPa amplitude ({nl120:.1f} mm, the paper {paper120:.1f} mm).**  To reach the paper's
{paper45:.1f} mm at 45 MPa with the arms of `paper_case.md`, the initial tip velocity has to be
{s["initial_tip_velocity"][2]:g} m/s: the arms then swing through metres (arm 1's tip between
x = {a["tip_x_range_m"][0]:.1f} and {a["tip_x_range_m"][1]:.1f} m, the base pitching through
{a["base_pitch_max_deg"]:.0f} degrees; Figs. 9 and 10), far outside the linear regime.  At 45 MPa
the response is still close to the linear one ({nl45:.1f} mm nonlinear, {lin45:.1f} mm linear with
all modes, {s["beating_predictor_mm_45MPa"]:.1f} mm from the two-mode beating predictor,
`cmsr beating`).  At 120 MPa it is not: the array edge vibrates at {dom["120MPa"]["edge"]:.3f} Hz
(the dominant peak of its spectrum; the array's free-base f1 is {f120["arrays_free_base"][0]:.3f} Hz)
while the base's pitch rate oscillates at {dom["120MPa"]["base_pitch_rate"]:.3f} Hz (the arms'
f1 is {f1_120:.4f} Hz), and 3 x {f1_120:.4f} = {3 * f1_120:.3f} Hz: a 3:1 superharmonic resonance of
the arms' first mode with the arrays' first mode, which a linear analysis cannot see.  Three checks:
- it is sharp in E: {sharp};
- it scales like a cubic term: at {scale:g} of the excitation ({xs["initial_tip_velocity"][2]:g} m/s)
  the 120 MPa amplitude is {q120["nonlinear"]:.2f} mm against {q120["linear"]:.2f} mm linear; the
  excess, {q120["nonlinear"] - q120["linear"]:.2f} mm, compares with {nl120:.1f} mm x ({scale:g})³ =
  {cubic:.2f} mm, while at 45 MPa the reduced excitation gives {q45["nonlinear"]:.2f} mm nonlinear
  ({scale:g} x {nl45:.1f} mm would be {nl45 * scale:.2f} mm) and {q45["linear"]:.2f} mm linear: no
  cubic excess;
- the linear all-modes model, which is the paper's own analysis (Sec. 4), reproduces the paper:
  the 45/120 MPa amplitude ratio is {ratio_lin:.2f} (paper {ratio_paper:.1f}), and with the
  excitation scaled so that 45 MPa gives {paper45:.1f} mm, 120 MPa gives {scaled120:.2f} mm
  (paper {paper120:.1f} mm, {100 * (scaled120 - paper120) / paper120:+.1f} %).
So the beating mechanism and the design rule are reproduced; the paper's nonlinear 120 MPa run
evidently did not meet this superharmonic resonance, most likely because its (unknown)
excitation was smaller relative to its arms, or its arm first frequency sat elsewhere in the
printed window [{PRINTED_WINDOW_120MPA_F1[0]}, {PRINTED_WINDOW_120MPA_F1[1]}) Hz: 3 f1 sweeps
{window3[0]:.3f}-{window3[1]:.3f} Hz across that window, and the resonance needs 3 f1 within a few
per cent of the array frequency.  Fig. 16's share ({share120:.1f} % at 120 MPa, {share45:.1f} % at
45 MPa) and the right half of Fig. 18 follow from this one difference.

**The nonlinear Fig. 18 away from the 3:1 resonance.**  (Near it means 3 f1 within
{100 * SUPERHARMONIC_BAND:.0f} % of the free-base array f1: {near3_text}.)  The linear curve peaks at
f2 = {lin_peak["arm_f2_hz"]:.3f} Hz ({lin_peak["E_MPa"]:g} MPa, {lin_peak["amplitude_linear_mm"]:.1f} mm),
where the arms' f2 meets the free-base array frequency, and falls on both sides - the paper's
shape.  Away from the resonance the nonlinear curve peaks at {nl_peak["E_MPa"]:g} MPa
({nl_peak["amplitude_mm"]:.1f} mm) and is {nl_at_lin_peak:.1f} mm at
{lin_peak["E_MPa"]:g} MPa: at this excitation the large arm motion detunes the pair (the arms'
effective frequency under metre-scale motion is not the linearized one), so the nonlinear
resonance moves.

**The 50 N first frequency ({f50["arms"][0]:.4f} Hz, the paper {P["arms_hz_45MPa_50N"][0]:.2f} Hz).**
Our equilibrium under 50 N on the +z cable of module 1 (routing radius
{1e3 * s["routing_radius_m"]:g} mm: module 1 bends by {tc["module1_bend_deg"]:.0f} degrees, tip at
({", ".join(f"{x:.2f}" for x in tc["equilibrium_tip_position_m"])}) m) gives f2 =
{f50["arms"][1]:.4f} Hz, but f1 goes from {f45["arms"][0]:.4f} to {f50["arms"][0]:.4f} Hz: the cable
force is a follower load, and its tangent stiffness softens the first mode.  The routing radius
does not help: from {radii[0]:g} to {radii[-1]:g} mm (a {bends[0]:.0f} to {bends[-1]:.0f} degree
bend) f1 stays within {min(f1s):.4f}-{max(f1s):.4f} Hz while f2 moves from {f2s[0]:.3f} to
{f2s[-1]:.3f} Hz.  The paper does not say which cable carries the tension or how it is routed, so
we report the difference.

| routing radius (mm) | module 1 bend (degrees) | arm f1 (Hz) | arm f2 (Hz) |
|---|---|---|---|
""")
    for r in routing:
        out.append(f"| {r['radius_mm']:g} | {r['module1_bend_deg']:.1f} | {r['arm_hz'][0]:.4f} "
                   f"| {r['arm_hz'][1]:.4f} |\n")
    out.append("\n## Figures\n\n")
    for stem in paper.FIGURES:
        out.append(f"![{figure_title(stem)}](figures/{stem}.png)\n")
    out.append("""
The 20-point sweep of `cmsr sweep` (a smaller excitation, 80 s runs; its command is in
[cli/sweep.md](cli/sweep.md)) shows the same linear-regime shape:
[figures/sweep_fig18.png](figures/sweep_fig18.png).
""")
    return "".join(out)
