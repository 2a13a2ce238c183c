"""The determinism contract across thread counts and CPU kinds (README, "A tour of the Python
API"): the simulator gives the same bits on any number of threads and on its AVX-512 and AVX2
paths (the baseline path within rounding), and a policy's samples and adaptations do not depend
on the thread count, on the narrow paths of an AVX2-only CPU too.

The narrow paths are forced in a child process: ``GVS_SIMD`` caps the simulator's dispatch,
``ATEN_CPU_CAPABILITY`` torch's own kernels and ``MKL_ENABLE_INSTRUCTIONS`` its matrix products
(an AVX2-only CPU runs those; their threaded sums split by thread count).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from didp import sim

#: The environment of an AVX2-only CPU (AMD EPYC and the like).
AVX2_ONLY = {"GVS_SIMD": "avx2", "ATEN_CPU_CAPABILITY": "avx2", "MKL_ENABLE_INSTRUCTIONS": "AVX2"}

SIMULATE = """
import sys, numpy as np
from didp import sim
theta = sim.sample_theta(12, rng=3)
tips = sim.simulate(theta, record_every=500).tip[:, -1]
tip, jac = sim.rollout_jacobian(theta[:3])
np.savez(sys.argv[1], tips=tips, jac=jac, level=sim.simd_level())
"""

EVALUATE = """
import json, sys, numpy as np, torch
from didp import eval as didp_eval, sim
data, run, out = sys.argv[1:4]
goals = didp_eval.load_goals(data, "test", 6)
res = {}
for threads in (1, 2):
    torch.set_num_threads(threads)  # as `python -m didp.eval --threads` would run on k cores
    for tta in ("none", "head"):
        r = didp_eval.evaluate(goals, run=run, tta=tta, seed=0, threads=threads)
        res[f"{tta}-{threads}"] = r.arrays["tip"].tolist()
res["levels"] = [sim.simd_level(), torch.backends.cpu.get_cpu_capability()]
json.dump(res, open(out, "w"))
"""


def _child(script: str, args: list[str], env: dict[str, str]) -> subprocess.CompletedProcess:
    # What a user gets: MKL's default numerics (conftest turns on its strict reproducibility
    # for the rest of the suite).
    full = {k: v for k, v in os.environ.items() if k != "MKL_CBWR"} | env
    return subprocess.run([sys.executable, "-c", script, *args], env=full, capture_output=True,
                          text=True, timeout=600)


def _has_avx512() -> bool:
    return sim.simd_level() == "avx512"


def test_simulator_paths_give_the_same_bits_and_the_baseline_rounding(tmp_path: Path) -> None:
    levels = (["avx512"] if _has_avx512() else []) + ["avx2", "baseline"]
    if sim.simd_level() == "baseline":
        levels = ["baseline"]  # a CPU without AVX2: nothing narrower to compare
    out = {}
    for level in levels:
        path = tmp_path / f"{level}.npz"
        done = _child(SIMULATE, [str(path)], {"GVS_SIMD": level})
        assert done.returncode == 0, done.stderr
        out[level] = np.load(path)
        assert str(out[level]["level"]) == level  # the cap took effect
    if "avx512" in out:  # both FMA paths sum in the same order
        np.testing.assert_array_equal(out["avx512"]["tips"], out["avx2"]["tips"])
        np.testing.assert_array_equal(out["avx512"]["jac"], out["avx2"]["jac"])
    if "avx2" in out:  # separate multiply and add: rounding-level differences, 1e-14 m measured
        np.testing.assert_allclose(out["baseline"]["tips"], out["avx2"]["tips"], rtol=0, atol=1e-10)
        assert np.all(np.isfinite(out["baseline"]["jac"]))


def test_a_bad_simd_setting_is_named() -> None:
    done = _child("import didp.sim", [], {"GVS_SIMD": "sse9"})
    assert done.returncode != 0
    assert "GVS_SIMD: expected avx512, avx2 or baseline (or unset), got 'sse9'" in done.stderr


#: A policy of the size that is deployed: a tiny one's matrix products are too small for torch
#: to split across threads, so only a real size can show a thread dependence.
CHECKPOINT = Path(__file__).resolve().parents[1] / "checkpoints" / "didp-cpu-full-il"


@pytest.mark.parametrize("narrow", [False, True], ids=["native", "avx2-only"])
def test_policy_evaluations_do_not_depend_on_the_thread_count(dataset: Path, tmp_path: Path,
                                                              narrow: bool) -> None:
    out = tmp_path / "tips.json"
    done = _child(EVALUATE, [str(dataset), str(CHECKPOINT), str(out)],
                  AVX2_ONLY if narrow else {})
    assert done.returncode == 0, done.stderr
    res = json.loads(out.read_text())
    if narrow and sim.simd_level() != "baseline":
        assert res["levels"][0] == "avx2"
    for tta in ("none", "head"):
        assert res[f"{tta}-1"] == res[f"{tta}-2"], tta
