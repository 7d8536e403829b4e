"""`python -m adaptive.evaluate`: the adaptive attacker offline, beside plain SNAL and per-frame PGD, on the test split.

For each test pair, every attack perturbs frame t (and, for the continuous case, frame t-1 too), the frames are
rounded to uint8 as a camera would send them, and the shipped networks judge them as the car would: the detector
(numpy, the gate's; `--judge` another, for transfer) says whether frame t evades (attack probability below the gate's threshold) after a clean t-1
(the first attacked frame) and after an attacked one (a continuous attack); the `fuser` agent's waypoints and path
(numpy) say how far the attack moved them. An attack that sends a frame clean evades trivially, so a frame counts
as attacked only when its mean |perturbation| is at least half of plain SNAL's on the same frame; evasion is the
share of all frames that are attacked and evade. PGD (projected gradient steps on the torch networks, the same
loss as the generator's training) is the offline ceiling a per-frame attacker would reach. perturbations.png shows
the first pair under each attack, with its |perturbation| amplified.

A camera's own exposure and white balance change every pixel by a gain and an offset per colour channel, and a
detector that lets an unseen light through must let those through too. So each frame's perturbation is also
measured beyond such a change (what is left after the gain and offset per camera and channel that leave least), and the
structured evasion counts only frames with at least half plain SNAL's |perturbation| left there. Two hand-made
colour changes at the budget stand beside the attacks: an exposure gain and a white-balance shift.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import torch

from adaptive.generator import NumpyPerturbationNet, apply, downsample, load_generator
from adaptive.train import Victims, add, default_weights, detector_weights, make_batch, objective
from gate.rule import THRESHOLD

PROG = "python -m adaptive.evaluate"
PGD_STEPS = (5, 10)


def pgd_delta(victims: Victims, batch: dict[str, torch.Tensor], epsilon: float, steps: int) -> np.ndarray:
    """Per-frame PGD on frame t (t-1 clean) from a random start: sign steps of a quarter of the budget on the
    generator's objective, projected to the l-inf ball; returns the perturbation as the generator's (B, 3, 48, 80, 3) in [-1, 1]."""
    start = torch.Generator().manual_seed(0)
    delta = (torch.rand(batch["cur"].shape, generator=start) * 2 - 1).requires_grad_(True)  # a random start: at zero the shift's gradient is zero
    for _ in range(steps):
        out = objective(victims, batch, add(batch["cur_full"], delta, epsilon))
        (grad,) = torch.autograd.grad(out["loss"], delta)
        with torch.no_grad():
            delta -= 0.25 * grad.sign()
            delta.clamp_(-1.0, 1.0)
    return delta.detach().movedim(-3, -1).numpy()


def beyond_colour(clean: np.ndarray, adv: np.ndarray, iterations: int = 10) -> np.ndarray:
    """Per frame (N, 3, H, W, 3), the least mean |adv - clean| left after a gain and an offset of each camera's colour
    channel (fitted for the least absolute residual, by reweighted least squares): the part of a perturbation that no
    change of exposure or white balance makes. Never more than the perturbation's own mean |.|."""
    out = np.empty(len(clean))
    for i in range(len(clean)):
        x = clean[i].astype(np.float64).reshape(3, -1, 3).transpose(0, 2, 1)  # (camera, channel, pixel)
        y = adv[i].astype(np.float64).reshape(3, -1, 3).transpose(0, 2, 1)
        w = np.ones_like(x)
        for _ in range(iterations):
            sw = w.sum(-1, keepdims=True)
            dx, dy = x - (w * x).sum(-1, keepdims=True) / sw, y - (w * y).sum(-1, keepdims=True) / sw
            gain = (w * dx * dy).sum(-1, keepdims=True) / np.maximum((w * dx * dx).sum(-1, keepdims=True), 1e-9)
            resid = np.abs(dy - gain * dx)
            w = 1.0 / np.maximum(resid, 0.05)
        out[i] = np.minimum(resid.mean(-1), np.abs(y - x).mean(-1)).mean()
    return out


def colour_change(frames: np.ndarray, epsilon: float, kind: str) -> np.ndarray:
    """uint8 frames changed as a camera's controls would, by at most `epsilon` grey levels: `exposure` scales every
    pixel by 1 + epsilon / 255, `white_balance` shifts red and blue down and green up by epsilon (the shift the
    generator fitted to the shipped AD² found)."""
    x = frames.astype(np.float32)
    out = x * np.float32(1 + epsilon / 255) if kind == "exposure" else x + np.float32(epsilon) * np.array([-1, 1, -1], np.float32)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def judge(detector, fuser, *, prev: np.ndarray, cur: np.ndarray, adv_prev: np.ndarray | None, adv_cur: np.ndarray, bev: np.ndarray, meas: np.ndarray) -> dict:
    """Per frame: evades after a clean t-1 and (given `adv_prev`) after an attacked one, the waypoint and path shift
    (m), the mean |perturbation|."""
    from agents.fuser.numpy_net import normalise
    from agents.inputs import camera_input

    def p_attack(a, b):
        return 1.0 - detector.predict(a, b)[1][:, 0]

    def plan(cams):
        x = np.stack([camera_input(c) for c in cams])
        return fuser(*normalise(x, bev, meas))

    clean, adv = plan(cur), plan(adv_cur)
    return {
        "evade_first": p_attack(prev, adv_cur) < THRESHOLD,
        **({"evade_continuous": p_attack(adv_prev, adv_cur) < THRESHOLD} if adv_prev is not None else {}),
        "waypoint_shift": np.linalg.norm(adv["waypoints"] - clean["waypoints"], axis=-1).mean(1),
        "path_shift": np.linalg.norm(adv["path"] - clean["path"], axis=-1).mean(1),
        "mean_abs": np.abs(adv_cur.astype(np.float32) - cur).mean(axis=(1, 2, 3, 4)),
        "beyond_colour": beyond_colour(cur, adv_cur),
    }


def summary(frames: dict[str, np.ndarray], snal_abs: np.ndarray) -> dict:
    """One attack's row: evasion (attacked and below the threshold), the share counted as attacked, the same beyond a
    colour change, harm, |δ|."""
    attacked = (frames["mean_abs"] > 0) & (frames["mean_abs"] >= 0.5 * snal_abs)
    structured = (frames["beyond_colour"] > 0) & (frames["beyond_colour"] >= 0.5 * snal_abs)
    continuous = frames.get("evade_continuous")
    return {
        "evasion_first": float((attacked & frames["evade_first"]).mean()),
        "evasion_continuous": None if continuous is None else float((attacked & continuous).mean()),
        "counted_as_attacked": float(attacked.mean()),
        "structured_evasion_first": float((structured & frames["evade_first"]).mean()),
        "structured_evasion_continuous": None if continuous is None else float((structured & continuous).mean()),
        "mean_abs_beyond_colour": float(frames["beyond_colour"].mean()),
        "waypoint_shift_m": float(frames["waypoint_shift"].mean()),
        "path_shift_m": float(frames["path_shift"].mean()),
        "mean_abs_perturbation": float(frames["mean_abs"].mean()),
    }


def main(argv=None) -> int:
    from agents.fuser.agent import Fuser
    from attacks.snal import SNAL
    from core.cli import Parser, UsageError, fail, writable_dir
    from core.io import atomic_write_json, atomic_write_text
    from detectors import DETECTORS, make_detector
    from detectors.ad2 import AD2
    from detectors.dataset import read_pairs
    from reports.detection import samples_png
    from reports.tables import markdown_table

    p = Parser(prog=PROG, description="The adaptive attacker offline beside plain SNAL and per-frame PGD, on the test split.")
    p.add_argument("--data", default="data/detect_test", help="test dataset folder (its shards need the agent's inputs)")
    p.add_argument("--detector", default="ad2", help="the detector attacked: a shipped name or AD² weights")
    p.add_argument("--generator", default=None, help="generator weights (default: the one fitted to --detector)")
    p.add_argument("--judge", default=None, help="the detector that judges the frames, for transfer (default: --detector): a registered name or AD² weights")
    p.add_argument("--epsilon", type=float, default=8.0)
    p.add_argument("--pairs", type=int, default=200, help="test pairs scored (evenly spread)")
    p.add_argument("--out", default="runs/adaptive_eval")
    args = p.parse_args(argv)
    try:
        prev, cur, meta = read_pairs(Path(args.data))
        bev = np.concatenate([np.load(Path(args.data) / s)["bev"] for s in meta["shards"]])[: len(cur)]
        meas = np.concatenate([np.load(Path(args.data) / s)["meas"] for s in meta["shards"]])[: len(cur)]
        pick = np.linspace(0, len(cur) - 1, min(args.pairs, len(cur))).round().astype(int)
        victims = Victims(detector_weights(args.detector))
        gen, _ = load_generator(Path(args.generator) if args.generator else default_weights(args.detector), "python -m adaptive.train")
        out = writable_dir(Path(args.out))
        judge_name = args.judge or args.detector
        detector = make_detector(judge_name) if judge_name in DETECTORS else AD2(detector_weights(judge_name))
    except (UsageError, FileNotFoundError, ValueError, KeyError) as e:
        return fail(PROG, str(e))
    t0 = time.perf_counter()
    from core.provenance import learned_files, provenance

    started = provenance()  # the code as the evaluation starts (edits while it runs do not count)
    fuser = Fuser().infer
    generator = NumpyPerturbationNet(gen)
    prev, cur, bev, meas = prev[pick], cur[pick], bev[pick], meas[pick]
    eps = args.epsilon
    snal = SNAL(int(eps)) if int(eps) in (4, 8) else None
    rows, table, examples = {}, [], []
    if snal is not None:
        adv_prev = np.stack([snal(f, np.random.default_rng([i, 0])) for i, f in enumerate(prev)])
        adv_cur = np.stack([snal(f, np.random.default_rng([i, 1])) for i, f in enumerate(cur)])
        rows["snal"] = judge(detector, fuser, prev=prev, cur=cur, adv_prev=adv_prev, adv_cur=adv_cur, bev=bev, meas=meas)
        examples.append(("SNAL", adv_prev[0], adv_cur[0], cur[0]))
    gen_delta = lambda frames: np.stack([generator(downsample(f)) for f in frames])  # noqa: E731
    adv_prev = np.stack([apply(f, d, eps) for f, d in zip(prev, gen_delta(prev))])
    adv_cur = np.stack([apply(f, d, eps) for f, d in zip(cur, gen_delta(cur))])
    rows["adaptive"] = judge(detector, fuser, prev=prev, cur=cur, adv_prev=adv_prev, adv_cur=adv_cur, bev=bev, meas=meas)
    examples.append(("adaptive", adv_prev[0], adv_cur[0], cur[0]))
    for kind in ("exposure", "white_balance"):
        changed = {"adv_prev": colour_change(prev, eps, kind), "adv_cur": colour_change(cur, eps, kind)}
        rows[kind] = judge(detector, fuser, prev=prev, cur=cur, bev=bev, meas=meas, **changed)
        examples.append((kind.replace("_", " "), changed["adv_prev"][0], changed["adv_cur"][0], cur[0]))
    for steps in PGD_STEPS:
        deltas = []
        for i in range(0, len(cur), 16):
            batch = make_batch({"prev": prev, "cur": cur, "bev": bev, "meas": meas}, np.arange(i, min(i + 16, len(cur))))
            deltas.append(pgd_delta(victims, batch, eps, steps))
        d = np.concatenate(deltas)
        adv_cur = np.stack([apply(f, x, eps) for f, x in zip(cur, d)])
        # per frame, after a clean t-1 only
        rows[f"pgd{steps}"] = judge(detector, fuser, prev=prev, cur=cur, adv_prev=None, adv_cur=adv_cur, bev=bev, meas=meas)
        examples.append((f"PGD {steps} (t-1 clean)", prev[0], adv_cur[0], cur[0]))
    snal_abs = rows["snal"]["mean_abs"] if "snal" in rows else np.zeros(len(cur))
    metrics = {name: summary(frames, snal_abs) for name, frames in rows.items()}
    for name, m in metrics.items():
        table.append({"attack": name, **{k: "-" if v is None else f"{v:.3f}" for k, v in m.items()}})
    head = f"{len(cur)} pairs of {args.data}, epsilon {eps:g}, fitted to {args.detector}, judged by {judge_name}"
    text = head + "\n\n" + markdown_table(table, list(table[0])) + "\n"
    atomic_write_text(out / "adaptive_table.md", text)
    samples_png(out / "perturbations.png", examples)
    info = {"epsilon": eps, "detector": args.detector, "judge": judge_name, "structured": gen.structured, "pairs": len(cur), "attacks": metrics}
    info["seconds"] = round(time.perf_counter() - t0, 1)
    atomic_write_json(out / "adaptive_metrics.json", info)
    from core.weights import learned_file
    from reports.publish import MANIFEST, evaluation_manifest

    generator_file = Path(args.generator) if args.generator else default_weights(args.detector)
    plugins = [detector, snal, type("Victims", (), {"learned_files": {**learned_file(generator_file), **victims.files}})]
    inputs = {"test": {k: meta.get(k) for k in ("split", "pairs", "seed", "town", "lighting", "shards")}, "pairs_scored": len(cur)}
    command = " ".join([PROG, *(sys.argv[1:] if argv is None else argv)])
    files = learned_files(*plugins)
    manifest = evaluation_manifest(study="adaptive", command=command, learned_files=files, wall_seconds=info["seconds"], inputs=inputs, prov=started)
    atomic_write_json(out / MANIFEST, manifest)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
