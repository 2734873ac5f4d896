"""The FMI 3 layer under AddressSanitizer + UndefinedBehaviorSanitizer: every block's FMI 3 binary
rebuilt from its own ``sources/`` with ``-fsanitize=address,undefined`` runs the FMI 3 fuzz
(tests/test_fmi3.py's :func:`fuzz3`) and a mixed FMI 2 / FMI 3 master run through the sanitized
native core (its FMI 3 adapters), in a child process with the ASan runtime preloaded, clean."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from models.registry import BLOCKS
from test_sanitizers import run_sanitized, runtime, sanitized_core, sanitized_fmu

pytestmark = pytest.mark.slow
HERE = Path(__file__).resolve().parent
SEQUENCES = 60

CHILD = r"""
import json, sys
cfg = json.load(open(sys.argv[1]))
sys.path.insert(0, cfg["tests"])
import cosim.native.build as native
from pathlib import Path
native._core = native.load_core(Path(cfg["core"]))
from test_fmi3 import Raw3, fuzz3
calls = 0
for name, path in cfg["fmus"].items():
    raw = Raw3(path)
    statuses = fuzz3(raw, len(name), cfg["sequences"], cfg["sampled"][name])
    assert {0, 3} <= statuses, (name, statuses)
import os, warnings, numpy as np, cosim
os.environ["ARMCOSIM_NO_ENSURE"] = "1"
ref = cosim.load(cfg["ssd"])
mixed = cosim.load(cfg["ssd"])
with warnings.catch_warnings():
    warnings.simplefilter("error")
    for c in mixed.loaded.components[1::2]:
        mixed.use(c.name, cfg["fmus"][c.fmu.stem])
a, b = ref.simulate(stop_time=0.05), mixed.simulate(stop_time=0.05)
assert all(np.array_equal(a[k], b[k]) for k in a.columns)
print("CLEAN fmi3 fuzz on", len(cfg["fmus"]), "FMUs and a mixed master run")
"""


def test_fmi3_layer_under_address_sanitizer(build3, tmp_path, monkeypatch):
    from test_fmi3 import _sampled
    from tiny_systems import standin_build
    root = standin_build(tmp_path / "build", names=("trajectory", "pd", "arm2dof"))
    monkeypatch.setenv("ARMCOSIM_BUILD", str(root))
    out = tmp_path / "fmus3"
    out.mkdir()
    fmus = {name: str(sanitized_fmu(build3(name), out, "address")) for name in BLOCKS}
    cfg = {"fmus": fmus, "sampled": {n: _sampled(n) for n in BLOCKS}, "sequences": SEQUENCES,
           "core": str(sanitized_core("address")), "tests": str(HERE), "ssd": "pd"}
    (tmp_path / "cfg.json").write_text(json.dumps(cfg))
    (tmp_path / "child.py").write_text(CHILD)
    stdout, report = run_sanitized(tmp_path / "child.py", tmp_path / "cfg.json", runtime("address"), tmp_path)
    assert "CLEAN fmi3 fuzz" in stdout, report[-3000:]
