"""Build CMSR.fmu: ``python build_fmu.py [--config models/paper_case.toml] [--output models/CMSR.fmu]``.

See docs/fmu.md; the work is done by :func:`cmsr_fmu.fmu.build.build_fmu`.
"""

from cmsr_fmu.fmu.build import main

if __name__ == "__main__":
    raise SystemExit(main())
