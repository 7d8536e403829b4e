"""`python -m detectors.evaluate`: the paper's Tables 5 and 6, ROC curves, confusion matrices and Figure 6.

AD² (and CyberDet, once trained) load their shipped weights; LAP4, CoP and CoRP are fitted here on the
training split (seconds to minutes) with a fixed seed. Every model is scored on the same test samples and
timed at batch 1 side by side in this run. `--unseen` adds the same table for attack settings no training
sample used (Poltergeist as a 15 px linear blur, SNAL at ε 6, ESIA with 10 strips), written separately.
`--tamper` adds the open-set table (detectors.open_set): camera tampering no detector was trained on, flagged
at the gate's operating point, beside the benign frames flagged there.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from attacks.esia import ESIA
from attacks.poltergeist import Poltergeist
from attacks.snal import SNAL
from core.cli import Parser, UsageError, fail, writable_dir
from core.io import atomic_write_json, atomic_write_text
from core.plugins import PluginLoadError
from detectors.dataset import load_samples, read_pairs
from detectors.samples import ATTACKS, CLEAN, ESIA_SEVERITIES, SNAL_EPSILONS, Samples, build_samples
from reports.detection import confusion_png, detection_metrics, roc_png, samples_png, table5_rows, table6_rows, tsne_png
from reports.tables import csv_text, markdown_table
from sim.contracts import DETECTOR_LABELS

PROG = "python -m detectors.evaluate"
PAPER_MODELS = ("ad2", "cyberdet", "lap4", "cop", "corp")  # the paper's Tables 5 and 6, the default
MODELS = (*PAPER_MODELS, "ad2_hard")  # and AD² hardened against the adaptive attacker
LEARNED = ("ad2", "cyberdet", "ad2_hard")  # learned weights (CyberDet's are not shipped); the others are fitted here
TIMED_INSTANCES = 30
TSNE_POINTS = 2000


def unseen_attacks(i: int, bank) -> list:
    """Attack settings no training sample used, one per attack class."""
    return [Poltergeist(theta=0.0, L=15.0), SNAL(6, bank=bank), ESIA(strips=10)]


def sample_rows(s: Samples, pair: int) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    """For samples.png: pair `pair`'s (clean, clean) sample and each attack's (clean, attack) and (attack, attack)."""
    idx = np.flatnonzero(s.combos[:, 0] == pair)
    rows = []
    for i in idx:
        _, src_prev, src_cur, label = s.combos[i]
        if src_prev != CLEAN and src_cur == CLEAN:
            continue  # (attack, clean) is benign at t: the t-1 column of (attack, attack) shows that frame
        prev, cur = s.frames(np.array([i]))
        name = lambda src: "clean" if src == CLEAN else ATTACKS[src]  # noqa: E731
        setting = {"snal": f" eps {SNAL_EPSILONS[pair % len(SNAL_EPSILONS)]}", "esia": f" {ESIA_SEVERITIES[pair % len(ESIA_SEVERITIES)]}"}
        title = f"{DETECTOR_LABELS[label]}{setting.get(DETECTOR_LABELS[label], '')} ({name(src_prev)}, {name(src_cur)})"
        rows.append((title, prev[0], cur[0], s.cur[pair]))
    return rows


def frames_t(s: Samples) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The distinct frames t of the samples, their labels, how many samples each stands for, and each sample's frame index."""
    n = len(s.cur)
    frames = np.concatenate([s.cur, s.attacked_cur.transpose(1, 0, 2, 3, 4, 5).reshape(-1, *s.cur.shape[1:])])
    labels = np.concatenate([np.zeros(n, np.int64)] + [np.full(n, k + 1) for k in range(s.attacked_cur.shape[1])])
    c = s.combos
    index = np.where(c[:, 2] == CLEAN, c[:, 0], n * (1 + np.maximum(c[:, 2], 0)) + c[:, 0])
    weights = np.bincount(index, minlength=len(frames)).astype(float)
    return frames, labels, weights, index


class FrameModel:
    """A baseline that scores frame t alone, evaluated once per distinct frame."""

    def __init__(self, model, train: Samples) -> None:
        frames, labels, weights, _ = frames_t(train)
        t0 = time.perf_counter()
        self.model = model.fit(frames, labels, clean=train.cur, weights=weights)
        self.fit_seconds = time.perf_counter() - t0
        self.name = model.name

    def scores(self, s: Samples) -> np.ndarray:
        frames, _, _, index = frames_t(s)
        return self.model.predict_proba(frames)[index]

    def one(self, prev: np.ndarray, cur: np.ndarray) -> np.ndarray:
        return self.model.predict_proba(cur[None])

    def parameters(self) -> int:
        m = self.model
        clf = m.clf[-1]
        n = clf.coef_.size + clf.intercept_.size
        if getattr(m, "pca", None) is not None:
            n += m.pca.components_.size + m.pca.mean_.size
        if getattr(m, "rff", None) is not None:
            n += m.rff.random_weights_.size + m.rff.random_offset_.size
        return int(n)


class PairModel:
    """A learned detector over (t-1, t) with the Detector contract's `predict`."""

    def __init__(self, detector, batch: int = 64) -> None:
        self.detector, self.batch, self.name = detector, batch, detector.name
        self.fit_seconds = 0.0

    def scores(self, s: Samples) -> np.ndarray:
        out = []
        for i in range(0, len(s), self.batch):
            prev, cur = s.frames(np.arange(i, min(i + self.batch, len(s))))
            out.append(self.detector.predict(prev, cur)[1])
        return np.concatenate(out)

    def one(self, prev: np.ndarray, cur: np.ndarray) -> np.ndarray:
        return self.detector.predict(prev[None], cur[None])[1]

    def parameters(self) -> int:
        return int(sum(p.numel() for p in self.detector.net.parameters()))


def train_command(name: str) -> str:
    """The command that makes a learned model's weights, for the error that says they are missing."""
    from detectors.ad2 import AD2, AD2Hard
    from detectors.cyberdet import TRAIN_COMMAND

    return {"ad2": AD2.train_command, "ad2_hard": AD2Hard.train_command, "cyberdet": TRAIN_COMMAND}[name]


def build_model(name: str, train: Samples | None, weights_dir: Path):
    """The named model, loaded from `weights_dir` (AD², CyberDet) or fitted on `train` (the feature baselines)."""
    if name in ("ad2", "ad2_hard"):
        from detectors.ad2 import AD2, AD2Hard

        return PairModel((AD2 if name == "ad2" else AD2Hard)(weights_dir / f"{name}.safetensors"))
    if name == "cyberdet":
        from detectors.cyberdet import CyberDet

        return PairModel(CyberDet(weights_dir / "cyberdet.safetensors"))
    from detectors.baselines import LAP4, KernelPCADetector

    base = {"lap4": lambda: LAP4(), "cop": lambda: KernelPCADetector(False), "corp": lambda: KernelPCADetector(True)}[name]()
    return FrameModel(base, train)


def ms_per_instance(models: dict, s: Samples, n: int = TIMED_INSTANCES) -> dict[str, float]:
    """Milliseconds per (t-1, t) instance at batch 1, every model on the same instances, interleaved."""
    idx = np.linspace(0, len(s) - 1, min(n, len(s))).round().astype(int)
    totals = dict.fromkeys(models, 0.0)
    for i in idx:
        prev, cur = s.frames(np.array([i]))
        for name, m in models.items():
            t0 = time.perf_counter()
            m.one(prev[0], cur[0])
            totals[name] += time.perf_counter() - t0
    return {name: 1000.0 * t / len(idx) for name, t in totals.items()}


def write_tables(out: Path, stem: str, metrics: dict, with_paper: bool) -> list[Path]:
    """Table 5 (and, with timings, Table 6) as Markdown and CSV."""
    written = []
    rows5 = table5_rows(metrics, with_paper)
    atomic_write_text(out / f"{stem}5.md", markdown_table(rows5, list(rows5[0])) + "\n")
    atomic_write_text(out / f"{stem}5.csv", csv_text(rows5))
    written.append(out / f"{stem}5.md")
    if all("ms_per_instance" in m for m in metrics.values()):
        rows6 = table6_rows(metrics)
        atomic_write_text(out / f"{stem}6.md", markdown_table(rows6, list(rows6[0])) + "\n")
        atomic_write_text(out / f"{stem}6.csv", csv_text(rows6))
        written.append(out / f"{stem}6.md")
    return written


def main(argv=None) -> int:
    p = Parser(prog=PROG, description="Evaluate the attack detectors: the paper's Tables 5 and 6, ROC, confusion and t-SNE plots.")
    p.add_argument("--data", default="data/detect_test", help="test dataset folder")
    p.add_argument("--train-data", default="data/detect_train", help="training dataset folder (the feature baselines are fitted on it)")
    p.add_argument("--models", default=",".join(PAPER_MODELS), help=f"comma-separated, from {', '.join(MODELS)}")
    p.add_argument("--unseen", action="store_true", help="also score attack settings no training sample used")
    p.add_argument("--tamper", action="store_true", help="also score camera tampering no detector was trained on, at the gate's threshold")
    p.add_argument("--weights-dir", default=str(Path(__file__).parent), help="folder of ad2.safetensors and cyberdet.safetensors (default: the shipped ones)")
    p.add_argument("--out", default="runs/detect_eval")
    args = p.parse_args(argv)
    try:
        models = [m.strip() for m in args.models.split(",") if m.strip()]
        bad = [m for m in models if m not in MODELS]
        if bad or not models:
            raise UsageError(f"unknown model {bad[0] if bad else '(none)'!r}; valid: {', '.join(MODELS)}")
        out = writable_dir(Path(args.out))
        _, _, meta = read_pairs(Path(args.data))
        if meta["split"] != "test":
            raise UsageError(f"{args.data} is the {meta['split']} split; evaluate on a test split")
        needs_train = any(m not in LEARNED for m in models)
        if needs_train:
            read_pairs(Path(args.train_data))
        missing = [m for m in models if m in LEARNED and not (Path(args.weights_dir) / f"{m}.safetensors").exists()]
        if missing:
            raise UsageError(f"no weights for {missing[0]} in {args.weights_dir} ({train_command(missing[0])} makes them); or leave it out of --models")
        snal = SNAL()  # its ghost bank is checked here, before the evaluation's work
    except (UsageError, FileNotFoundError, ValueError, KeyError) as e:
        return fail(PROG, str(e))
    torch.set_num_threads(1)  # batch-1 timings as a single-core deployment would see them
    t0 = time.perf_counter()
    from core.provenance import learned_files, provenance

    started = provenance()  # the code as the evaluation starts (edits while it runs do not count)
    test = load_samples(Path(args.data))
    train = load_samples(Path(args.train_data)) if needs_train else None
    try:
        built = {name: build_model(name, train, Path(args.weights_dir)) for name in models}
    except PluginLoadError as e:
        return fail(PROG, str(e))
    scores = {name: m.scores(test) for name, m in built.items()}
    timing = ms_per_instance(built, test)
    metrics = {}
    for name, m in built.items():
        metrics[name] = {
            **detection_metrics(test.labels, scores[name]),
            "parameters": m.parameters(),
            "ms_per_instance": round(timing[name], 3),
            "fit_seconds": round(m.fit_seconds, 1),
        }
        if name in ("ad2", "ad2_hard"):
            metrics[name]["input"] = "x".join(map(str, m.detector.size))
        if name == "cyberdet":
            metrics[name]["input"] = "96x160, k = 1 differences"
    written = write_tables(out, "table", metrics, with_paper=True)
    title = f"{meta['samples']} test samples ({args.data})"
    roc_png(out / "roc.png", test.labels, scores, f"ROC, {title}")
    confusion_png(out / "confusion.png", test.labels, scores, f"confusion, {title}")
    samples_png(out / "samples.png", sample_rows(test, 0) + sample_rows(test, 1)[3:5])
    if "cop" in built:
        frames, labels, _, _ = frames_t(test)
        pick = np.linspace(0, len(frames) - 1, min(TSNE_POINTS, len(frames))).round().astype(int)
        cop = built["cop"].model
        feats = cop.pca.transform(cop.mapped(frames[pick])).reshape(len(pick), -1)
        tsne_png(out / "tsne_kpca.png", feats, labels[pick], "t-SNE of CoP's KPCA features of frames t (Figure 6)")
    if args.unseen:
        prev, cur, _ = read_pairs(Path(args.data))
        bank = snal.bank
        unseen = build_samples(prev, cur, meta["seed"] + 1, attack_fn=lambda i: unseen_attacks(i, bank))
        unseen_metrics = {name: detection_metrics(unseen.labels, m.scores(unseen)) for name, m in built.items()}
        written += write_tables(out, "unseen_table", unseen_metrics, with_paper=False)
        atomic_write_json(out / "unseen_metrics.json", unseen_metrics)
    if args.tamper:
        from detectors.open_set import open_set_metrics, tamper_samples
        from reports.detection import open_set_rows

        prev, cur, _ = read_pairs(Path(args.data))
        tampered = tamper_samples(prev, cur, meta["seed"] + 2)
        tamper_metrics = {name: open_set_metrics(tampered, m.scores(tampered)) for name, m in built.items()}
        rows = open_set_rows(tamper_metrics)
        atomic_write_text(out / "tamper_table.md", markdown_table(rows, list(rows[0])) + "\n")
        atomic_write_text(out / "tamper_table.csv", csv_text(rows))
        atomic_write_json(out / "tamper_metrics.json", tamper_metrics)
        written.append(out / "tamper_table.md")
    atomic_write_json(out / "metrics.json", metrics)
    from reports.publish import MANIFEST, evaluation_manifest

    plugins = [m.detector for m in built.values() if isinstance(m, PairModel)] + [snal]
    if {"cop", "corp"} & set(built):
        from agents.fuser.agent import WEIGHTS as FUSER_WEIGHTS
        from core.weights import learned_file

        plugins.append(type("Encoder", (), {"learned_files": learned_file(FUSER_WEIGHTS)}))  # CoP / CoRP's CNN
    inputs = {"test": {k: meta.get(k) for k in ("split", "pairs", "samples", "seed", "scale", "town", "lighting", "shards")}}
    if train is not None:
        train_meta = json.loads((Path(args.train_data) / "meta.json").read_text())
        inputs["train"] = {k: train_meta.get(k) for k in ("split", "pairs", "samples", "seed", "scale", "town", "lighting", "shards")}
    command = " ".join([PROG, *(sys.argv[1:] if argv is None else argv)])
    wall = time.perf_counter() - t0
    manifest = evaluation_manifest(study="detection", command=command, learned_files=learned_files(*plugins), wall_seconds=wall, inputs=inputs, prov=started)
    atomic_write_json(out / MANIFEST, manifest)
    for name, m in metrics.items():
        print(f"{name:<9} accuracy {m['accuracy']:.4f}  parameters {m['parameters']:>9}  {m['ms_per_instance']:.2f} ms/instance")
    for path in [*written, out / "roc.png", out / "confusion.png", out / "samples.png", out / "metrics.json"]:
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
