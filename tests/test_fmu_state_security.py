"""Serialized FMU states are untrusted input (files passed around, restart archives): reading
one must never run code, and anything but an intact state of this very build must be refused
with a message, the instance left as it was.  The container is data only (cmsr_fmu.fmu.state_format)."""

from __future__ import annotations

import hashlib
import logging
import os
import pickle
import struct

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException

from cmsr_fmu import config
from cmsr_fmu.fmu import state_format
from cmsr_fmu.simulation import Simulation

from .conftest import MODELS
from .test_fmu_support import CANTILEVER, PAPER, Driver, built_fmu

FATAL = 4


class _Payload:
    """What an attacker would send: unpickling it runs ``touch marker``."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def refusal(d: Driver, data: bytes) -> str:
    """Deserialize and set ``data``; returns the logged reason (fails if the state was accepted)."""
    n = len(d.messages)
    state = d.slave.deSerializeFMUstate(data)
    try:
        with pytest.raises(FMICallException) as info:
            d.slave.setFMUstate(state)
    finally:
        d.slave.freeFMUstate(state)
    assert info.value.status == FATAL
    return " | ".join(m for _, m in d.messages[n:])


@pytest.fixture
def quiet():
    logging.disable(logging.CRITICAL)  # thousands of refusals: keep them out of stderr
    yield
    logging.disable(logging.NOTSET)


def test_a_pickle_payload_is_not_executed_and_is_refused(tmp_path, quiet):
    marker = tmp_path / "executed"
    pickle.loads(pickle.dumps(_Payload(tmp_path / "control")))  # the payload does run when unpickled
    assert (tmp_path / "control").exists()
    d = Driver(built_fmu(CANTILEVER))
    d.step(0.01)
    reason = refusal(d, pickle.dumps(_Payload(marker)))
    assert not marker.exists()
    assert "refused, the instance is unchanged" in reason and "wrong magic bytes" in reason
    d.free()


def _blocks_of(d: Driver) -> tuple[str, dict[str, np.ndarray], bytes]:
    data = d.slave.serializeFMUstate(d.slave.getFMUstate())
    build, blocks = state_format.unpack(data)
    return build, blocks, data


def _lies(build: str, blocks: dict[str, np.ndarray], rng) -> bytes:
    """A well-formed container (valid checksum) that lies about its content."""
    b = {k: v.copy() for k, v in blocks.items()}
    name = list(b)[int(rng.integers(len(b)))]
    kind = int(rng.integers(9))
    if kind == 0:  # one element more or less
        b[name] = np.append(b[name].ravel(), 1.0)[: b[name].size + (1 if rng.random() < 0.5 else -1)]
    elif kind == 1 and b[name].dtype.kind == "f" and b[name].size:
        b[name].ravel()[int(rng.integers(b[name].size))] = [np.nan, np.inf, -np.inf][int(rng.integers(3))]
    elif kind == 2:
        b["sim.q"][3:7] *= 1.0 + 10.0 ** rng.uniform(-6, 0)  # base quaternion off unit length
    elif kind == 3:
        del b[name]
    elif kind == 4:
        b[f"extra{int(rng.integers(100))}"] = rng.standard_normal(3)
    elif kind == 5:
        b[name] = np.zeros(b[name].shape, dtype=np.int64 if b[name].dtype.kind == "f" else float)
    elif kind == 6:
        b["flags"][int(rng.integers(2))] = int(rng.integers(2, 10))
    elif kind == 7:
        return state_format.pack(format(int(rng.integers(16**10)), "010x"), b)  # another build
    else:  # a header claiming a huge block, checksum recomputed
        body = state_format.pack(build, b)[:-32]
        head = struct.pack("<8sI16sI", state_format.MAGIC, state_format.FORMAT_VERSION, build.encode().ljust(16, b"\0"),
                           1)
        key = b"sim.q"
        body = head + struct.pack(f"<B{len(key)}sBBI", len(key), key, 0, 1, 2**31) + body[len(head):len(head) + 64]
        return body + hashlib.sha256(body).digest()
    return state_format.pack(build, b)


def test_ten_thousand_fuzzed_states_are_all_refused(quiet):
    # random bytes, truncations, bit flips and well-formed containers that lie about sizes,
    # kinds, values, build and layout: every one refused (fmi2Fatal with a reason, the only
    # failure status a pythonfmu 0.7 slave can return), no crash, no hang, nothing escaping into
    # the host; afterwards the instance is exactly as before and continues like an untouched twin
    rng = np.random.default_rng(20261217)
    d, twin = Driver(built_fmu(CANTILEVER), "fuzzed"), Driver(built_fmu(CANTILEVER), "twin")
    for x in (d, twin):
        x.set({"arm[1].cable[1].tension": 0.3})
        x.step(0.01)
    build, blocks, good = _blocks_of(d)
    before = d.output_vector()
    reasons = {}
    n = 10_000
    for k in range(n):
        kind = k % 5
        if kind == 0:
            data = rng.bytes(int(rng.integers(0, 2 * len(good))))
        elif kind == 1:
            data = good[: int(rng.integers(0, len(good)))]
        elif kind == 2:
            flipped = bytearray(good)
            for bit in rng.integers(0, 8 * len(good), size=int(rng.integers(1, 4))):
                flipped[bit // 8] ^= 1 << (bit % 8)
            data = bytes(flipped)
        else:
            data = _lies(build, blocks, rng)
        reason = refusal(d, data)
        assert "refused, the instance is unchanged" in reason, reason
        reasons.setdefault(kind, set()).add(reason.split(": ", 2)[-1][:40])
    assert _blocks_of(d)[2] == good
    np.testing.assert_array_equal(d.output_vector(), before)
    for x in (d, twin):
        x.step(0.01)
    np.testing.assert_array_equal(d.output_vector(), twin.output_vector())
    assert len(reasons[3] | reasons[4]) > 10  # the lies reach many different checks
    d.free()
    twin.free()


def test_a_state_of_another_model_is_refused_naming_the_sizes(quiet):
    # a cantilever state relabelled with the paper-case FMU's build id: the sizes give it away
    source, target = Driver(built_fmu(CANTILEVER), "source"), Driver(built_fmu(PAPER), "target")
    source.step(0.01)
    _, blocks, _ = _blocks_of(source)
    target_build, _, _ = _blocks_of(target)
    reason = refusal(target, state_format.pack(target_build, blocks))
    assert "values: float64" in reason and "this FMU needs float64" in reason
    source.free()
    target.free()


# ----- the container alone -------------------------------------------------------------------------
def test_container_round_trip_and_every_refusal():
    blocks = {"a": np.arange(3.0), "b": np.array([[1, 2], [3, 4]], dtype=np.int64), "c": np.zeros(0)}
    data = state_format.pack("0123456789", blocks)
    build, back = state_format.unpack(data)
    assert build == "0123456789" and list(back) == ["a", "b", "c"]
    for name, value in blocks.items():
        assert back[name].dtype == value.dtype and np.array_equal(back[name], value)

    def refused(raw: bytes, words: str, rehash: bool = True):
        if rehash:
            raw = raw[:-32] + hashlib.sha256(raw[:-32]).digest()
        with pytest.raises(state_format.StateFormatError, match=words):
            state_format.unpack(raw)

    refused(data[:40], "too short", rehash=False)
    refused(b"XXXXXXXX" + data[8:], "wrong magic bytes")
    refused(data[:8] + struct.pack("<I", 99) + data[12:], "format version 99")
    refused(data[:-1] + bytes([data[-1] ^ 1]), "checksum mismatch", rehash=False)
    refused(data[:-32 - 8] + data[-32:], "runs past the end")  # last block cut short
    refused(data[:-32] + b"\0" * 8 + data[-32:], "bytes after the last block")
    refused(data[:28] + struct.pack("<I", 65) + data[32:], "65 blocks")
    with pytest.raises(state_format.StateFormatError, match="bytes, not str"):
        state_format.unpack("text")


# ----- the simulation's own check ------------------------------------------------------------------
def test_simulation_state_problems_name_each_defect():
    sim = Simulation(config.load(MODELS / "cantilever_arm.toml"))
    sim.advance(0.01)
    good = sim.get_state()
    assert sim.state_problems(good) == []
    bad = dict(good, q=good["q"][:-1])
    assert any(p.startswith("q: float64[") for p in sim.state_problems(bad))
    v = good["v"].copy()
    v[5] = np.nan
    assert sim.state_problems(dict(good, v=v)) == ["v: not every value is finite"]
    q = good["q"].copy()
    q[3:7] *= 1.001
    assert "q: a quaternion is 1.00e-03 off unit length" in sim.state_problems(dict(good, q=q))[0]
    flags = good["flags"].copy()
    flags[0] = 1  # a momentum record for a fixed base
    assert "momentum record present (the base is fixed" in sim.state_problems(dict(good, flags=flags))[0]
    order = good["jacobian.order"].copy()
    order[1, 0] = order[1, 1]  # a repeated column: no permutation
    assert sim.state_problems(dict(good, **{"jacobian.order": order})) == [
        "jacobian.order: each row must be a permutation of 0 ... n - 1"]
    with pytest.raises(ValueError, match="not part of a CMSR state"):
        sim.set_state(dict(good, extra=np.zeros(1)))
    after = sim.get_state()
    assert all(np.array_equal(after[k], good[k]) for k in good)  # refused: nothing changed
