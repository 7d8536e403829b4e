"""Attack detectors: AD² and the paper's baselines, by registered name or a user's `file.py:Class`."""

from __future__ import annotations

from core.plugins import PluginLoadError, instantiate, load_plugin_class, plugin_name

DETECTORS = {
    "ad2": "detectors.ad2:AD2",
    "ad2_hard": "detectors.ad2:AD2Hard",
    "cyberdet": "detectors.cyberdet:CyberDet",
}


class DetectorLoadError(PluginLoadError):
    """A detector spec that cannot be loaded, or a detector whose weights are missing or bad (one line)."""


def make_detector(spec: str):
    """Instantiate the detector named by `spec` (a registered name or a `...:ClassName` reference)."""
    cls = load_plugin_class(spec, DETECTORS, "detector", error=DetectorLoadError)
    detector = instantiate(cls, spec, "detector", DetectorLoadError)
    for attr in ("reset", "observe", "predict"):
        if not callable(getattr(detector, attr, None)):
            raise DetectorLoadError(f"{spec!r} is not a Detector: it has no {attr}() method")
    name = plugin_name(detector, spec, cls.__name__, kind="detector", error=DetectorLoadError)
    try:
        detector.name = name  # read once: result.json names the detector by it
    except AttributeError:
        pass
    return detector
