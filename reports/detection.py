"""Detection results (the paper's Tables 5 and 6, ROC curves, confusion matrices, Figure 6's t-SNE) from
labels and class scores; metrics by scikit-learn, nothing here runs a simulator or a detector."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from sklearn.manifold import TSNE  # noqa: E402
from sklearn.metrics import confusion_matrix, roc_auc_score, roc_curve  # noqa: E402

from core.io import atomic_savefig  # noqa: E402
from core.labels import DETECTOR_LABELS  # noqa: E402

PAPER = Path(__file__).with_name("paper_detection.json")
NAMES = {"ad2": "AD²", "cyberdet": "CyberDet", "lap4": "LAP4", "cop": "CoP", "corp": "CoRP", "ad2_hard": "AD² hardened"}


def paper_figures() -> dict:
    """The paper's Tables 5 and 6, transcribed (reports/paper_detection.json)."""
    return json.loads(PAPER.read_text())


def detection_metrics(labels: np.ndarray, scores: np.ndarray) -> dict:
    """Accuracy, and per class one-vs-rest AUC, TPR and FPR of the arg-max decision."""
    labels, scores = np.asarray(labels), np.asarray(scores)
    pred = scores.argmax(1)
    per_class = {}
    for k, name in enumerate(DETECTOR_LABELS):
        pos, neg = labels == k, labels != k
        both = pos.any() and neg.any()
        per_class[name] = {
            "auc": float(roc_auc_score(pos, scores[:, k])) if both else float("nan"),
            "tpr": float((pred[pos] == k).mean()) if pos.any() else float("nan"),
            "fpr": float((pred[neg] == k).mean()) if neg.any() else float("nan"),
        }
    return {"accuracy": float((pred == labels).mean()), "samples": int(len(labels)), "per_class": per_class}


def _f(v: float) -> str:
    return "-" if v is None or (isinstance(v, float) and np.isnan(v)) else f"{v:.3f}"


def table5_rows(metrics: dict[str, dict], with_paper: bool = True) -> list[dict[str, str]]:
    """Table 5: accuracy and per-class AUC, TPR, FPR per model, with the paper's figure beside ours (ours / paper)."""
    paper = paper_figures()["table5"] if with_paper else {}
    rows = []
    for model, m in metrics.items():
        ref = paper.get(model)
        row = {"Method": NAMES.get(model, model), "Accuracy": _f(m["accuracy"]) + (f" / {ref['accuracy']:.3f}" if ref else "")}
        for stat in ("auc", "tpr", "fpr"):
            for k, cls in enumerate(DETECTOR_LABELS):
                ours = _f(m["per_class"][cls][stat])
                row[f"{stat.upper()} {cls}"] = ours + (f" / {ref[stat][k]:.3f}" if ref else "")
        rows.append(row)
    return rows


def table6_rows(metrics: dict[str, dict]) -> list[dict[str, str]]:
    """Table 6: parameters and ms per instance (batch 1, timed side by side), the paper's figures beside ours."""
    paper = paper_figures()["table6"]
    rows = []
    for model, m in metrics.items():
        ref = paper.get(model)
        rows.append(
            {
                "Method": NAMES.get(model, model),
                "Parameters (M)": f"{m['parameters'] / 1e6:.3f}" + (f" / {ref['parameters_m']}" if ref else ""),
                "ms per instance": f"{m['ms_per_instance']:.2f}" + (f" / {ref['ms_per_instance']} (GPU)" if ref else ""),
                "Input": m.get("input", "-"),
            }
        )
    return rows


def open_set_rows(metrics: dict[str, dict]) -> list[dict[str, str]]:
    """The open-set table: per model the share of benign frames flagged at the gate's threshold, then the TPR of each tampering family
    (and, where measured, over the pairs where the car moved, in brackets)."""
    rows = []
    for model, m in metrics.items():
        row = {"Method": NAMES.get(model, model), "benign flagged": f"{m['benign_fpr']:.3f}"}
        moving = m.get("tpr_moving", {})
        row.update({f"TPR {family}": f"{tpr:.3f}" + (f" ({moving[family]:.3f})" if family in moving else "") for family, tpr in m["tpr"].items()})
        rows.append(row)
    return rows


def roc_png(path, labels: np.ndarray, scores: dict[str, np.ndarray], title: str) -> None:
    """One panel per class: the one-vs-rest ROC curve of every model."""
    fig, axes = plt.subplots(1, len(DETECTOR_LABELS), figsize=(4 * len(DETECTOR_LABELS), 3.8), squeeze=False)
    for k, cls in enumerate(DETECTOR_LABELS):
        ax = axes[0, k]
        pos = labels == k
        for model, s in scores.items():
            if pos.any() and (~pos).any():
                fpr, tpr, _ = roc_curve(pos, s[:, k])
                ax.plot(fpr, tpr, lw=1.2, label=f"{NAMES.get(model, model)} (AUC {roc_auc_score(pos, s[:, k]):.3f})")
        ax.plot([0, 1], [0, 1], color="0.7", lw=0.6, ls="--")
        ax.set_title(f"{cls} vs rest", fontsize=10)
        ax.set_xlabel("false positive rate")
        ax.set_ylabel("true positive rate")
        ax.legend(fontsize=7, loc="lower right")
        ax.grid(alpha=0.3)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=110)
    plt.close(fig)


def confusion_png(path, labels: np.ndarray, scores: dict[str, np.ndarray], title: str) -> None:
    """Row-normalised confusion matrix of every model (rows: true class, columns: predicted)."""
    n = len(scores)
    fig, axes = plt.subplots(1, n, figsize=(3.6 * n, 3.6), squeeze=False)
    for ax, (model, s) in zip(axes[0], scores.items()):
        cm = confusion_matrix(labels, s.argmax(1), labels=range(len(DETECTOR_LABELS)))
        frac = cm / np.maximum(cm.sum(1, keepdims=True), 1)
        ax.imshow(frac, vmin=0, vmax=1, cmap="Blues")
        for i in range(len(DETECTOR_LABELS)):
            for j in range(len(DETECTOR_LABELS)):
                ax.text(j, i, f"{cm[i, j]}", ha="center", va="center", fontsize=8, color="white" if frac[i, j] > 0.5 else "black")
        ax.set_xticks(range(len(DETECTOR_LABELS)), DETECTOR_LABELS, rotation=30, fontsize=8)
        ax.set_yticks(range(len(DETECTOR_LABELS)), DETECTOR_LABELS, fontsize=8)
        ax.set_title(NAMES.get(model, model), fontsize=10)
        ax.set_xlabel("predicted")
        ax.set_ylabel("true")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=110)
    plt.close(fig)


def tsne_png(path, features: np.ndarray, labels: np.ndarray, title: str, seed: int = 0) -> None:
    """Figure 6: a 2-D t-SNE of (KPCA-mapped) features, coloured by class."""
    xy = TSNE(n_components=2, init="pca", perplexity=min(30.0, max(2.0, (len(features) - 1) / 3)), random_state=seed).fit_transform(features)
    fig, ax = plt.subplots(figsize=(6, 5))
    for k, cls in enumerate(DETECTOR_LABELS):
        m = labels == k
        ax.scatter(xy[m, 0], xy[m, 1], s=5, alpha=0.6, label=f"{cls} ({int(m.sum())})")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.legend(fontsize=8, markerscale=3)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=110)
    plt.close(fig)


def samples_png(path, rows: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]], gain: int = 16) -> None:
    """Dataset frames to look at: per row (title, frame t-1, frame t, clean frame t), the three cameras of
    t-1 and t and |t - clean t| times `gain`, so a faint SNAL ghost shows."""
    fig, axes = plt.subplots(len(rows), 3, figsize=(13, 1.45 * len(rows) + 0.4), squeeze=False)
    for ax_row, (title, prev, cur, clean) in zip(axes, rows):
        diff = np.clip(np.abs(cur.astype(int) - clean.astype(int)) * gain, 0, 255).astype(np.uint8)
        for ax, img, what in zip(ax_row, (prev, cur, diff), ("t-1", "t", f"|t - clean t| x {gain}")):
            ax.imshow(np.concatenate(list(img), axis=1))
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"{title}: {what}", fontsize=8)
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=110)
    plt.close(fig)
