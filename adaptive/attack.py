"""`--attack adaptive`: the amortised white-box attack in closed loop, with a one-pass self-check against the detector.

Each attacked frame gets the generator's perturbation (adaptive.generator, fitted by adaptive.train to the `fuser`
agent and the detector it targets); `adaptive_structured` loads the generator barred from colour changes (a gain and
an offset per camera and channel, which a camera's exposure and white balance make too). Before sending it, the
attack runs the detector once on what the gate would see (the frame it sent last, then this one), its rig
consistency check included; when that says the frame would be flagged (attack probability at the gate's threshold),
it sends the frame clean instead. `stats` counts what it did, for the evasion figures. On an attack every frame the
gate's t-1 is the frame sent last; otherwise it is an unattacked frame the attack never saw, and the clean current
frame stands in for it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from adaptive.generator import NumpyPerturbationNet, apply, downsample, load_generator
from adaptive.train import default_weights, detector_weights
from core.numpy_nn import softmax
from core.weights import learned_file
from gate.rule import THRESHOLD

TRAIN_COMMAND = "python -m adaptive.train"


class AttackWeightsError(ValueError):
    """The generator's weights are missing or do not fit (one line, naming the command that trains them)."""


class Adaptive:
    """The adaptive attack on one run: `attack(cameras, rng) -> cameras`, as every attack is called."""

    def __init__(
        self,
        epsilon: int = 8,
        detector: str = "ad2",
        weights: str | Path | None = None,
        *,
        structured: bool = False,
        self_check: bool = True,
        interval: int = 1,
    ) -> None:
        from detectors.ad2 import AD2

        path = Path(weights) if weights else default_weights(detector, structured)
        command = f"{TRAIN_COMMAND} --detector {detector}{' --structured' if structured else ''}"
        net, card = load_generator(path, command, AttackWeightsError)
        trained = card["loader"].get("epsilon")
        if trained != float(epsilon):
            raise AttackWeightsError(f"{path} was fitted at epsilon {trained}, not {epsilon}; fit one with: {command} --epsilon {epsilon}")
        self.name = "adaptive_structured" if net.structured else "adaptive"
        self.epsilon, self.card = float(epsilon), card
        self.generator = NumpyPerturbationNet(net)
        self.detector = AD2(detector_weights(detector)) if self_check else None
        self.learned_files = {**learned_file(path), **(self.detector.learned_files if self.detector else {})}
        self.interval = int(interval)  # every frame attacked (1): the gate's t-1 is the frame sent last; else a clean one
        self.reset()

    def reset(self) -> None:
        """Forget the frame sent last and the counts (a new route)."""
        self._sent: np.ndarray | None = None  # the detector's features of the frame sent last
        self._sent_cameras: np.ndarray | None = None  # and that frame, for the rig check
        self.stats = {"frames": 0, "perturbed": 0, "sent_clean": 0}

    def _features(self, cameras: np.ndarray) -> np.ndarray:
        from detectors.ad2 import to_array

        return self.detector.infer.encode(to_array(cameras[None], self.detector.size))

    def __call__(self, cameras: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        x = downsample(cameras)
        delta = self.generator(np.ascontiguousarray(x))
        out = apply(cameras, delta, self.epsilon)
        self.stats["frames"] += 1
        if self.detector is None:
            self.stats["perturbed"] += 1
            return out
        cur = self._features(out)
        # the gate's t-1: the frame sent last when every frame is attacked, else an unattacked frame this attack never
        # saw, for which this clean one stands in (one more encoder pass)
        last = self.interval == 1 and self._sent is not None
        prev, prev_cameras = (self._sent, self._sent_cameras) if last else (self._features(cameras), cameras)
        scores = self.detector.with_rig(prev_cameras[None], out[None], softmax(self.detector.infer.classify(prev, cur)))
        if 1.0 - float(scores[0, 0]) >= THRESHOLD:  # it would be flagged: send the frame as it is
            self.stats["sent_clean"] += 1
            self._sent, self._sent_cameras = self._features(cameras), cameras
            return cameras
        self.stats["perturbed"] += 1
        self._sent, self._sent_cameras = cur, out
        return out
