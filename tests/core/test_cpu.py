"""The project pins every library's CPU code path to AVX2 before they load (the same seed, the same run on any machine)."""

import importlib.util
import os
import subprocess
import sys

import pytest

from core.cpu import AVX512_PINS, PINS, SKX, cpu_flags, pins_for

needs_avx512 = pytest.mark.skipif("avx512f" not in cpu_flags(), reason="only an AVX-512 machine can show the cap")


def test_variables_set():
    for key, value in PINS.items():
        assert os.environ[key] == value


@pytest.mark.skipif("avx2" not in cpu_flags(), reason="the cap needs an AVX2 machine")
def test_torch_runs_avx2_kernels():
    import torch

    assert torch.backends.cpu.get_cpu_capability() == "AVX2"


@needs_avx512
def test_numpy_and_opencv_skip_avx512():
    import cv2
    from numpy._core._multiarray_umath import __cpu_features__

    assert not __cpu_features__["X86_V4"] and __cpu_features__["X86_V3"]  # numpy 2.4 dispatches by these groups
    line = cv2.getCPUFeaturesLine()
    assert "*AVX2" in line and "AVX512-SKX?" in line  # '?': found on the CPU, disabled


def test_late_import_warns(tmp_path):
    """In a checkout used without the set-up's install (no start-up hook: `python -S`, this process's path), a script
    that imports numpy before testbed is told that its results may differ from other machines."""
    env = {k: v for k, v in os.environ.items() if k not in PINS and k not in AVX512_PINS and k != "OPENCV_CPU_DISABLE"}
    code = f"import sys; sys.path[:0] = {sys.path!r}; import numpy, warnings; warnings.simplefilter('always'); import testbed"
    out = subprocess.run([sys.executable, "-S", "-c", code], capture_output=True, text=True, env=env, cwd=os.getcwd())
    assert out.returncode == 0 and "imported before the project" in out.stderr
    quiet = subprocess.run([sys.executable, "-c", "import testbed, numpy, cv2, torch"], capture_output=True, text=True, env=env)
    assert quiet.returncode == 0 and quiet.stderr == ""  # no library objects to its cap (OpenCV warns per missing feature)


def test_no_pins_where_the_kernels_cannot_run():
    """An x86-64 CPU without AVX2 or FMA would die on the Haswell kernels (seen under qemu -cpu Westmere): no pins there;
    an AVX2 CPU gets no AVX-512 caps (numpy and OpenCV object to them), an AVX-512 one does."""
    avx2 = {"sse4_2", "avx", "avx2", "fma"}
    assert pins_for("x86_64", {"sse4_2", "avx"}) == {} and pins_for("x86_64", {"avx2"}) == {}
    assert pins_for("aarch64", avx2) == {}
    assert pins_for("x86_64", avx2) == PINS
    assert pins_for("x86_64", avx2 | {"avx512f"}) == {**PINS, **AVX512_PINS, "OPENCV_CPU_DISABLE": "AVX512F"}
    assert pins_for("x86_64", avx2 | {"avx_vnni"})["OPENCV_CPU_DISABLE"] == "AVX_VNNI"  # Intel's client cores
    zen4 = avx2 | SKX | {"avx512ifma", "avx512vbmi", "avx512_vnni", "avx512_vbmi2", "avx512_bitalg", "avx512_vpopcntdq"}
    assert pins_for("x86_64", zen4)["OPENCV_CPU_DISABLE"] == "AVX512F,AVX512-COMMON,AVX512-SKX,AVX512-CLX,AVX512-CNL,AVX512-ICL"
    assert pins_for("x86_64", zen4 | {"avx_vnni"})["OPENCV_CPU_DISABLE"].endswith("AVX512-ICL,AVX_VNNI")  # Sapphire Rapids


installed = pytest.mark.skipif(
    importlib.util.find_spec("_ad2_testbed_startup") is None, reason="the project is not installed (pip install -r requirements.txt)"
)


def unpinned_env(**extra) -> dict[str, str]:
    """This process's environment without the pins (a shell that never ran the project), plus `extra`."""
    return {**{k: v for k, v in os.environ.items() if k not in PINS and k not in AVX512_PINS and k != "OPENCV_CPU_DISABLE"}, **extra}


@installed
def test_the_start_up_hook_runs_the_projects_cpu_py_not_one_on_pythonpath(tmp_path):
    """A folder on PYTHONPATH with its own core/cpu.py once had that file run at every Python start, pip's
    included; the hook runs the installed project's file by its path, so the pins still come from it."""
    (tmp_path / "core").mkdir()
    (tmp_path / "core" / "cpu.py").write_text("print('the other core/cpu.py ran')\n")
    code = "import os; print(os.environ.get('OPENBLAS_CORETYPE'))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=unpinned_env(PYTHONPATH=str(tmp_path)), cwd=tmp_path)
    assert out.returncode == 0 and out.stderr == "", out.stderr
    pinned = "avx2" in cpu_flags() and "fma" in cpu_flags()
    assert out.stdout.split() == ["Haswell" if pinned else "None"]


@installed
def test_the_start_up_hook_loads_no_heavy_module():
    """Every Python start of the environment pays for the hook: it imports no platform, pathlib, re or importlib.util
    (together about 15 ms a start)."""
    code = "import sys; print(sorted(m for m in ('platform', 'pathlib', 're', 'importlib.util') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=unpinned_env())
    assert out.returncode == 0 and out.stdout.strip() == "[]", out.stdout + out.stderr


def test_the_projects_cpu_py_is_found_from_the_installed_copys_folder(tmp_path):
    """An editable install's path file names the project folder; a wheel install has the package beside the copy."""
    from testbed.startup import PATH_FILE, project_cpu

    site, project = tmp_path / "site-packages", tmp_path / "project"
    (project / "core").mkdir(parents=True)
    (project / "core" / "cpu.py").write_text("")
    site.mkdir()
    assert project_cpu(str(site)) is None
    (site / PATH_FILE).write_text(f"{project}\n")
    assert project_cpu(str(site)) == str(project / "core" / "cpu.py")
    (site / PATH_FILE).unlink()
    (site / "core").mkdir()
    (site / "core" / "cpu.py").write_text("")
    assert project_cpu(str(site)) == str(site / "core" / "cpu.py")
