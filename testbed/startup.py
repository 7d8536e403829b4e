"""What runs at interpreter start once the project is installed: the CPU pins and the env's registration.

The README's set-up installs the project, and with it a `.pth` file in site-packages that Python runs before any
user code: `import _ad2_testbed_startup; _ad2_testbed_startup.start()` (this file, copied under that name by the
build). So a script that begins with `import gymnasium` or `from stable_baselines3 import PPO` loads numpy with the
kernels pinned (testbed/cpu.py) and finds `ad2testbed/TownDrive-v0` in gymnasium's registry without importing
`testbed`. It imports nothing but the standard library at start, and it does not import the `testbed` package (a
second clone run from its own folder still gets its own code); gymnasium imports `testbed.env` only when an env is
made. After editing this file, rerun the set-up so the copy in site-packages follows.
"""

from __future__ import annotations

import importlib.util
import sys

ENV_ID = "ad2testbed/TownDrive-v0"
ENTRY_POINT = "testbed.env:TownDrive"


def register(gymnasium) -> None:
    """Register the env in this gymnasium module's registry (once)."""
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point=ENTRY_POINT)


class RegisterOnImport:
    """A meta-path finder that lets gymnasium load as usual, then registers the env in it."""

    def find_spec(self, name, path=None, target=None):
        if name != "gymnasium":
            return None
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


def pin_cpu() -> None:
    """Run testbed/cpu.py (its import sets the pins) from wherever the project is installed, under a private name."""
    package = importlib.util.find_spec("testbed")
    if package is None or not package.submodule_search_locations:
        return
    spec = importlib.util.spec_from_file_location("_ad2_testbed_cpu", f"{package.submodule_search_locations[0]}/cpu.py")
    if spec is None or spec.loader is None:
        return
    spec.loader.exec_module(importlib.util.module_from_spec(spec))


def start() -> None:
    """The `.pth` file's call: pins first (before anything can load numpy), then the registration hook."""
    try:
        pin_cpu()
        register_env()
    except Exception as e:  # a broken start must not break every Python program of the environment
        print(f"ad2-testbed start-up skipped: {type(e).__name__}: {e}", file=sys.stderr)
