"""The paper's feature baselines (its supplementary material), on frame t of each sample, fitted with scikit-learn.

- LAP4: the variance of the Laplacian of each grey camera image (3 features), then logistic regression.
- CoP / CoRP (Fang et al., kernel PCA for OOD detection via explicit feature maps): per camera, the
  `fuser` agent's camera-encoder features z (192-d; no ImageNet weights can be fetched here, so the
  network trained in this project stands in), mapped by phi_cos(z) = z / |z| (CoP) or by random Fourier
  features of that (CoRP: RBF kernel gamma 3, M 4096, scikit-learn's RBFSampler); a PCA fitted on clean
  training frames keeps components up to 0.85 explained variance; the reconstruction error of each
  camera (3 features) goes to a logistic regression.
"""

from __future__ import annotations

import cv2
import numpy as np
from sklearn.decomposition import PCA
from sklearn.kernel_approximation import RBFSampler
from sklearn.linear_model import LogisticRegression
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler

EXPLAINED_VARIANCE = 0.85
RFF_GAMMA, RFF_COMPONENTS = 3.0, 4096


def laplacian_variance(cameras: np.ndarray) -> np.ndarray:
    """uint8 (N, 3, H, W, 3) -> (N, 3): the variance of the Laplacian of each camera's grey image."""
    out = np.empty(cameras.shape[:2])
    for i, frame in enumerate(cameras):
        for c, img in enumerate(frame):
            out[i, c] = cv2.Laplacian(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), cv2.CV_64F).var()
    return out


def _classifier(seed: int):
    return make_pipeline(StandardScaler(), LogisticRegression(max_iter=2000, random_state=seed))


class LAP4:
    """Variance of the Laplacian per camera, then multinomial logistic regression."""

    name = "lap4"

    def __init__(self, seed: int = 0) -> None:
        self.clf = _classifier(seed)

    def features(self, cameras: np.ndarray) -> np.ndarray:
        return np.log1p(laplacian_variance(cameras))

    def fit(self, cameras: np.ndarray, labels: np.ndarray, clean: np.ndarray | None = None, weights: np.ndarray | None = None) -> LAP4:
        """Fit on frames t (N, 3, H, W, 3) and their labels (`weights`: how many samples each frame stands for)."""
        self.clf.fit(self.features(cameras), labels, logisticregression__sample_weight=weights)
        return self

    def predict_proba(self, cameras: np.ndarray) -> np.ndarray:
        """(N, 4) class probabilities of frames t."""
        return self.clf.predict_proba(self.features(cameras))


class FuserFeatures:
    """The `fuser` agent's camera encoder as a frozen feature extractor: (N, 3, H, W, 3) uint8 -> (N, 3, 192)."""

    def __init__(self) -> None:
        from agents.fuser.agent import WEIGHTS, load_weights
        from agents.fuser.model import FuserNet
        from agents.fuser.numpy_net import NumpyFuserNet

        net = FuserNet()
        load_weights(net, WEIGHTS, "python -m agents.fuser.train")
        self.encoder = NumpyFuserNet(net.eval())  # numpy, as the agent drives: the same bits on any x86-64 CPU

    def __call__(self, cameras: np.ndarray, batch: int = 8) -> np.ndarray:
        from agents.inputs import camera_input

        out = []
        for i in range(0, len(cameras), batch):
            x = np.stack([camera_input(f) for f in cameras[i : i + batch]])  # (B, 3, 48, 80, 3)
            x = x.astype(np.float32) / np.float32(255.0) - np.float32(0.5)
            out.append(self.encoder.camera_features(x.reshape(-1, *x.shape[2:])).reshape(len(x), 3, -1))
        return np.concatenate(out).astype(np.float64)


class KernelPCADetector:
    """CoP (`rff=False`) or CoRP (`rff=True`): per-camera reconstruction errors of a PCA on mapped features."""

    def __init__(self, rff: bool, seed: int = 0, features=None) -> None:
        self.name = "corp" if rff else "cop"
        self.rff = RBFSampler(gamma=RFF_GAMMA, n_components=RFF_COMPONENTS, random_state=seed) if rff else None
        self.features = features
        self.pca: PCA | None = None
        self.clf = _classifier(seed)

    def mapped(self, cameras: np.ndarray) -> np.ndarray:
        """(N, 3, H, W, 3) frames -> (N * 3, D) mapped encoder features, one row per camera."""
        if self.features is None:
            self.features = FuserFeatures()
        z = self.features(cameras)
        flat = z.reshape(-1, z.shape[-1])
        cos = flat / np.maximum(np.linalg.norm(flat, axis=1, keepdims=True), 1e-12)
        if self.rff is None:
            return cos
        if not hasattr(self.rff, "random_weights_"):
            self.rff.fit(cos[:1])  # draws omega and the offsets from the seed (only the feature count is used)
        return self.rff.transform(cos)

    def log_errors(self, cameras: np.ndarray) -> np.ndarray:
        """(N, 3): log squared reconstruction error of each camera's mapped features under the clean PCA."""
        phi = self.mapped(cameras)
        recon = self.pca.inverse_transform(self.pca.transform(phi))
        return np.log(((phi - recon) ** 2).sum(1) + 1e-12).reshape(len(cameras), 3)

    def fit(self, cameras: np.ndarray, labels: np.ndarray, clean: np.ndarray, weights: np.ndarray | None = None) -> KernelPCADetector:
        """Fit the PCA on `clean` frames (N, 3, H, W, 3), then the classifier on the labelled frames' errors."""
        self.pca = PCA(n_components=EXPLAINED_VARIANCE, svd_solver="full").fit(self.mapped(clean))
        self.clf.fit(self.log_errors(cameras), labels, logisticregression__sample_weight=weights)
        return self

    def predict_proba(self, cameras: np.ndarray) -> np.ndarray:
        """(N, 4) class probabilities of frames t."""
        return self.clf.predict_proba(self.log_errors(cameras))
