"""Pin the CPU code paths of torch/oneDNN/MKL, numpy/OpenBLAS and OpenCV to AVX2.

These libraries pick their kernels by the CPU they find, so an AVX-512 machine and an AVX2 machine
compute slightly different floats, and a closed loop turns one changed bit into another run. Capping
every library at AVX2 + FMA (x86-64-v3, what any x86 machine of the last decade has) makes the same
seed give the same run on all of them. The variables are read when each library loads or first
computes, so this module must run before numpy, torch or cv2 are imported: `core/__init__.py`
imports it first (any project module imports core), and so do `agents/__init__.py` and `tests/conftest.py`. It sets them itself,
overriding the caller's, because results must not depend on a user's shell.

The caps do not make torch agree across CPU vendors: MKL honours `MKL_CBWR=AVX2` only on Intel CPUs
(on AMD it runs its AUTO branch) and oneDNN is bitwise reproducible only on one platform. So the
learned agents drive on a numpy copy of their network (agents/fuser/numpy_net.py), whose matmuls run
in OpenBLAS's Haswell kernels; torch is left to training and the detectors.
"""

from __future__ import annotations

import os
import sys

AVX512_NUMPY = "X86_V4 AVX512_ICL AVX512_SPR"  # numpy 2.4's dispatch targets above x86-64-v3
SKX = {"avx512f", "avx512cd", "avx512bw", "avx512dq", "avx512vl"}
OPENCV_ABOVE_AVX2 = (  # OpenCV's dispatch targets above x86-64-v3 and the CPU flags each needs: OpenCV warns at every start
    ("AVX512F", {"avx512f"}),  # about a feature it is asked to disable that the CPU lacks, so only those the CPU has are named
    ("AVX512-COMMON", {"avx512f", "avx512cd"}),
    ("AVX512-SKX", SKX),
    ("AVX512-CLX", SKX | {"avx512_vnni"}),
    ("AVX512-CNL", SKX | {"avx512ifma", "avx512vbmi"}),
    ("AVX512-ICL", SKX | {"avx512ifma", "avx512vbmi", "avx512_vnni", "avx512_vbmi2", "avx512_bitalg", "avx512_vpopcntdq"}),
    ("AVX_VNNI", {"avx_vnni"}),
)

PINS = {
    "ATEN_CPU_CAPABILITY": "avx2",  # ATen's vectorised kernels
    "ONEDNN_MAX_CPU_ISA": "AVX2",  # oneDNN's JIT convolutions and matmuls
    "DNNL_MAX_CPU_ISA": "AVX2",  # the same, under oneDNN's older name
    "MKL_ENABLE_INSTRUCTIONS": "AVX2",  # MKL's BLAS behind torch.nn.Linear
    "MKL_CBWR": "AVX2,STRICT",  # MKL's conditional numerical reproducibility
    "OPENBLAS_CORETYPE": "Haswell",  # numpy's and SciPy's OpenBLAS kernels
    "OPENBLAS_NUM_THREADS": "1",  # threaded OpenBLAS reductions sum in a core-count-dependent order
}
AVX512_PINS = {  # only where the CPU has AVX-512: elsewhere those kernels never run, and numpy objects to disabling what
    "NPY_DISABLE_CPU_FEATURES": AVX512_NUMPY,  # the CPU lacks
}


def cpu_flags() -> set[str]:
    """The CPU's feature flags from /proc/cpuinfo (empty where there is none, e.g. macOS): the first CPU's line, read
    without the rest (the file holds one entry per core, slow to generate whole on a large machine at every start)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def machine() -> str:
    """The CPU architecture as platform.machine() names it, without importing platform (milliseconds at every start)."""
    if hasattr(os, "uname"):
        return os.uname().machine
    import platform  # Windows

    return platform.machine()


def pins_for(machine: str, flags: set[str]) -> dict[str, str]:
    """The variables to set on a machine of this architecture with these CPU flags: none off x86-64, and none on an
    x86-64 CPU without AVX2 and FMA, where the Haswell and AVX2 kernels the pins ask for would be illegal instructions."""
    if machine.lower() not in ("x86_64", "amd64") or not {"avx2", "fma"} <= flags:
        return {}
    pins = {**PINS, **(AVX512_PINS if "avx512f" in flags else {})}
    opencv = [name for name, needs in OPENCV_ABOVE_AVX2 if needs <= flags]  # OpenCV's dispatched SIMD loops
    if opencv:
        pins["OPENCV_CPU_DISABLE"] = ",".join(opencv)
    return pins


def pin() -> None:
    """Set pins_for(this machine) before the libraries load; warn where there are none on x86-64 or they come too late."""
    flags, arch = cpu_flags(), machine()
    pins = pins_for(arch, flags)
    if not pins:
        if arch.lower() in ("x86_64", "amd64") and flags:
            import warnings

            warnings.warn("this CPU lacks AVX2 or FMA: its kernels are unpinned, so runs differ from other machines'", RuntimeWarning, stacklevel=3)
        return  # ARM machines (Apple silicon) run other kernels anyway
    inherited = all(os.environ.get(k) == v for k, v in pins.items())  # e.g. a subprocess of a pinned run
    os.environ.update(pins)
    late = [m for m in ("numpy", "torch", "cv2") if m in sys.modules]
    if late and not inherited:
        import warnings

        warnings.warn(
            f"{', '.join(late)} imported before the project: its CPU kernels are already chosen, so results may differ from other machines; import core first",
            RuntimeWarning,
            stacklevel=3,
        )


pin()
