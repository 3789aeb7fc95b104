"""The kernels' disk cache recompiles a kernel when a jitted function it calls from another module changes
(numba's own cache index is stamped with the kernel's file alone), and still loads it when nothing changed."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from app.core.jit import source_files, source_stamp

ROOT = Path(__file__).resolve().parents[2]

DEP = '''from app.core.jit import kernel


@kernel("float64(float64)")
def bump(x):
    return x + {step}
'''
MAIN = '''from app.core.jit import kernel
from kpkg.dep import bump


@kernel("float64(float64)")
def run(x):
    return bump(x) * 2.0
'''
PROBE = "import kpkg.main as m; print(m.run(1.0), sum(m.run.stats.cache_hits.values()))"


def _run(tmp_path: Path) -> tuple[float, int]:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache"), "PYTHONDONTWRITEBYTECODE": "1",
           "PYTHONPATH": os.pathsep.join([str(tmp_path), str(ROOT)])}
    env.pop("NUMBA_DISABLE_JIT", None)
    out = subprocess.run([sys.executable, "-c", PROBE], env=env, cwd=tmp_path, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    value, hits = out.stdout.split()
    return float(value), int(hits)


def test_a_changed_callee_in_another_module_recompiles_the_cached_kernel_that_calls_it(tmp_path):
    pkg = tmp_path / "kpkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "dep.py").write_text(DEP.format(step="1.0"))
    (pkg / "main.py").write_text(MAIN)
    assert _run(tmp_path) == (4.0, 0)  # compiled and cached
    assert _run(tmp_path) == (4.0, 1)  # nothing changed: loaded from the cache
    main_before = (pkg / "main.py").stat()
    (pkg / "dep.py").write_text(DEP.format(step="2.0"))  # the kernel's own file is untouched
    assert (pkg / "main.py").stat().st_mtime_ns == main_before.st_mtime_ns
    assert _run(tmp_path) == (6.0, 0)  # recompiled from the new callee (numba's stamp alone: a stale 4.0)
    assert _run(tmp_path) == (6.0, 1)


def test_the_safety_kernels_stamp_covers_the_planner_it_calls_and_nothing_it_does_not_import():
    from app.robots import planning, safety_kernel

    files = {p.relative_to(ROOT).as_posix() for p in source_files(safety_kernel.step.py_func)}
    assert {"app/robots/safety_kernel.py", "app/robots/planning.py", "app/core/jit.py"} <= files
    assert "app/teleop/service.py" not in files
    assert source_stamp(safety_kernel.step.py_func) != source_stamp(planning.braking_speed_scalar.py_func)
