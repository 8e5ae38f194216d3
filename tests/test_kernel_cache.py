"""A user's kernel loads from the disk cache whatever name its module was imported under.

numba's cache entry of a compiled function records the module it was compiled in, and
loading it imports that module; numba's own key ignores it. So a plant compiled as
``examples.unicycle.model`` (``python -m examples.unicycle.main``) made ``python
examples/unicycle/main.py`` (where the module is ``model``) fail with ``No module named
'examples'``, and the reverse with ``No module named 'model'``. flexilc's kernel cache keys
each entry on the module's name too (flexilc.core.compiled).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import flexilc

SRC = Path(flexilc.__file__).resolve().parents[1]

PLANT = '''\
import numpy as np
from flexilc import DYNAMICS_SIGNATURE, typed_kernel


@typed_kernel(DYNAMICS_SIGNATURE)
def dynamics(x, u, params, out):
    out[0] = params[0] * x[0] + u[0]


def check():
    out = np.zeros(1)
    dynamics(np.array([2.0]), np.array([0.5]), np.array([3.0]), out)
    print("module", __name__, "f", out[0])


if __name__ == "__main__":
    check()
'''

MAIN = '''\
try:  # imported as part of the package
    from .plant import check
except ImportError:  # run as a script from its own folder
    from plant import check

check()
'''

# the one plant imported three ways: in a package, as a script's sibling, as the script
FORMS = {
    "package": (["-m", "userpkg.main"], "userpkg.plant"),
    "script": (["userpkg/main.py"], "plant"),
    "main": (["userpkg/plant.py"], "__main__"),
    # no source file (as typed at a prompt): numba cannot cache it, it compiles every run
    "inline": (["-c", PLANT.replace('if __name__ == "__main__":', "if True:")], "__main__"),
}


def _run(tmp_path: Path, cache: str, form: str) -> str:
    args, module = FORMS[form]
    env = dict(os.environ, PYTHONPATH=str(SRC), NUMBA_CACHE_DIR=str(tmp_path / cache),
               NUMBA_DEBUG_CACHE="1")
    done = subprocess.run([sys.executable, *args], cwd=tmp_path, env=env,
                          capture_output=True, text=True)
    assert done.returncode == 0, f"{form} after others in {cache}:\n{done.stderr[-2000:]}"
    assert f"module {module} f 6.5" in done.stdout, done.stdout
    return done.stdout


def test_a_user_kernel_runs_in_every_form_in_any_order_and_stays_cached(tmp_path):
    package = tmp_path / "userpkg"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "plant.py").write_text(PLANT)
    (package / "main.py").write_text(MAIN)
    # package first, then script, then the plant as __main__; each a second time: loaded
    for form in ("package", "script", "main"):
        assert "data saved" in _run(tmp_path, "first", form)
    for form in ("package", "script"):
        out = _run(tmp_path, "first", form)
        assert "data loaded" in out and "data saved" not in out, form
    # the reverse order, in a cache of its own
    for form in ("script", "package"):
        assert "data saved" in _run(tmp_path, "reverse", form)
    assert "[cache]" not in _run(tmp_path, "reverse", "inline")
