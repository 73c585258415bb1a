"""benchmarks/bench_montecarlo.py refuses option combinations it could not honour, before any run."""

import importlib.util
from pathlib import Path

import pytest

_SPEC = importlib.util.spec_from_file_location(
    "bench_montecarlo", Path(__file__).resolve().parents[2] / "benchmarks" / "bench_montecarlo.py")
bm = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(bm)


@pytest.mark.parametrize("argv, match", [
    (["--widths", "--detector-model", "m.json"], "the widths would be dropped"),
    (["--width-noise", "0.2", "0.5"], "needs --widths"),
    (["--width-gate", "0.19"], "together with --widths"),
])
def test_incompatible_options_are_refused(argv, match, capsys):
    with pytest.raises(SystemExit) as e:
        bm.main(["--seeds", "0:1", *argv])
    assert e.value.code == 2, f"exit status {e.value.code}, expected 2"
    assert match in capsys.readouterr().err
