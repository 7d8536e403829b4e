"""What runs at interpreter start once the project is installed: the CPU pins and the env's registration.

The README's set-up installs the project, and with it a `.pth` file in site-packages that Python runs before any
user code: `import _ad2_testbed_startup; _ad2_testbed_startup.start()` (this file, copied under that name by the
build). So a script that begins with `import gymnasium` or `from stable_baselines3 import PPO` loads numpy with the
kernels pinned (core/cpu.py) and finds `ad2testbed/TownDrive-v0` in gymnasium's registry without importing
`testbed`. It imports nothing but the standard library at start, and it does not import the `testbed` package (a
second clone run from its own folder still gets its own code); gymnasium imports `testbed.env` only when an env is
made. After editing this file, rerun the set-up so the copy in site-packages follows.

The pins run the installed project's own core/cpu.py, found by file path, never by searching sys.path: a
`core/cpu.py` in a PYTHONPATH folder or the current directory is not run at every start. An editable install
(`pip install -e .`, the set-up's) finds it in the folder its path file in site-packages names; a wheel install
finds it beside this copy.

The pins apply to the whole environment, not only to the testbed: every Python program of it (pip, a notebook,
another project's scripts) starts with them, and they overwrite what the shell set, e.g. OPENBLAS_NUM_THREADS=1
(one BLAS thread), OPENBLAS_CORETYPE=Haswell, MKL_ENABLE_INSTRUCTIONS=AVX2, ONEDNN_MAX_CPU_ISA=AVX2 and, on AVX-512
CPUs, NPY_DISABLE_CPU_FEATURES and OPENCV_CPU_DISABLE (core/cpu.py lists them all). Numerical code of other
projects in the same environment then runs single-threaded BLAS and AVX2 kernels; give them an environment of
their own where that matters.
"""

from __future__ import annotations

import os
import sys

ENV_ID = "ad2testbed/TownDrive-v0"
ENTRY_POINT = "testbed.env:TownDrive"
PATH_FILE = "_ad2_testbed.pth"  # written beside this copy by an editable install: the project's folder, one line
CPU_MODULE = "_ad2_testbed_cpu"  # the private name core/cpu.py runs under at start


def register(gymnasium) -> None:
    """Register the env in this gymnasium module's registry (once)."""
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point=ENTRY_POINT)


class RegisterOnImport:
    """A meta-path finder that lets gymnasium load as usual, then registers the env in it."""

    def find_spec(self, name, path=None, target=None):
        if name != "gymnasium":
            return None
        import importlib.util  # here, not at start: it costs milliseconds that most programs never need

        sys.meta_path.remove(self)  # find the real gymnasium with the finders after this one; one registration is enough
        spec = importlib.util.find_spec(name)
        if spec is None or spec.loader is None:
            return spec
        exec_module = spec.loader.exec_module

        def exec_and_register(module) -> None:
            exec_module(module)
            register(module)

        spec.loader.exec_module = exec_and_register  # this spec's own loader instance
        return spec


def register_env() -> None:
    """Register the env now if gymnasium is loaded, else as soon as it is."""
    if "gymnasium" in sys.modules:
        register(sys.modules["gymnasium"])
    elif not any(isinstance(f, RegisterOnImport) for f in sys.meta_path):
        sys.meta_path.insert(0, RegisterOnImport())


def project_cpu(site: str) -> str | None:
    """The installed project's core/cpu.py, for this copy in the folder `site`: in the project folder the editable
    install's path file names, else beside this copy (a wheel install); None where neither holds one."""
    folders = []
    try:
        with open(os.path.join(site, PATH_FILE)) as f:
            folders = [line.strip() for line in f if line.strip() and not line.startswith(("#", "import"))]
    except OSError:
        pass
    for folder in [*folders, site]:
        path = os.path.join(folder, "core", "cpu.py")
        if os.path.isfile(path):
            return path
    return None


def pin_cpu() -> None:
    """Run the installed project's core/cpu.py (its import sets the pins), by its file path, under a private name."""
    path = project_cpu(os.path.dirname(os.path.abspath(__file__)))
    if path is None:
        return
    from importlib.machinery import SourceFileLoader  # cheap: the import system's own, already loaded

    loader = SourceFileLoader(CPU_MODULE, path)
    module = type(sys)(CPU_MODULE)
    module.__file__, module.__loader__ = path, loader
    loader.exec_module(module)


def start() -> None:
    """The `.pth` file's call: pins first (before anything can load numpy), then the registration hook."""
    try:
        pin_cpu()
        register_env()
    except Exception as e:  # a broken start must not break every Python program of the environment
        print(f"ad2-testbed start-up skipped: {type(e).__name__}: {e}", file=sys.stderr)
