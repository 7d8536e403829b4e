"""Train Stable-Baselines3's PPO on the Gymnasium env for a few thousand steps and draw its learning curve.

    pip install -e ".[rl]"          # Stable-Baselines3, beside the README's set-up
    python examples/train_ppo.py    # town1/smoke, 4096 steps, about ten minutes on two cores

The env is made in the layout RL libraries' encoders take as it is: the three cameras side by side as one image and
the lidar as a bird's-eye image, so SB3's MultiInputPolicy puts a CNN on each; actions are steer and one accel in
[-1, 1] (throttle above 0, brake below), so a Gaussian policy centred on 0 neither stands still nor brakes itself. It writes `curve.png` and `curve.json` (per
rollout: the mean reward per step and the route completion reached) and `ppo.zip` under `--out`.
"""

from __future__ import annotations

import gymnasium as gym  # isort: skip  (first on purpose: the installed project pins the CPU kernels at interpreter start)

import argparse
import json
import os
import sys
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

ENV_ID = "ad2testbed/TownDrive-v0"  # registered at interpreter start once the project is installed: no `import testbed`


@dataclass(frozen=True)
class Settings:
    """One settings dataclass for the example's only entry point (every field is a command-line flag)."""

    route: str = "town1/smoke"
    traffic: str = "light"
    width: int = 64  # per camera; SB3's CNN needs images of at least 36 x 36
    height: int = 48
    steps: int = 4096  # environment steps of training
    rollout: int = 256  # steps per PPO rollout (one point of the curve)
    seed: int = 0
    out: str = "runs/ppo"


def parse(argv: list[str] | None = None) -> Settings:
    """Settings from the command line (argparse: a bad value is one usage line and exit status 2)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for f in fields(Settings):
        parser.add_argument(f"--{f.name}", type=type(f.default), default=f.default)
    settings = Settings(**vars(parser.parse_args(argv)))
    if settings.steps < settings.rollout or settings.rollout < 2:
        parser.error("--steps must be at least --rollout, and --rollout at least 2")
    return settings


def make_env(s: Settings) -> gym.Env:
    """The env in the layout SB3's encoders take as it is, actions in [-1, 1]."""
    return gym.make(ENV_ID, route=s.route, traffic=s.traffic, width=s.width, height=s.height, cameras="side_by_side", lidar="bev", actions="steer_accel")


def plot(curve: list[dict], path: Path) -> None:
    """The learning curve: mean reward per step and route completion, per rollout."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [c["steps"] for c in curve]
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot(steps, [c["mean_reward"] for c in curve], "o-", color="tab:blue")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("mean reward per step (m)", color="tab:blue")
    right = ax.twinx()
    right.plot(steps, [c["route_completion"] for c in curve], "s--", color="tab:orange")
    right.set_ylabel("route completion reached (%)", color="tab:orange")
    ax.set_title("PPO on the testbed env, per rollout", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """Train, then write the curve (PNG and JSON) and the policy."""
    s = parse(argv)
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback

    out = Path(s.out)
    out.mkdir(parents=True, exist_ok=True)
    curve: list[dict] = []

    class Curve(BaseCallback):
        """After each rollout: its mean reward per step and the best route completion its infos reported."""

        def __init__(self) -> None:
            super().__init__()
            self.completion = 0.0

        def _on_step(self) -> bool:
            self.completion = max(self.completion, max(i["route_completion"] for i in self.locals["infos"]))
            return True

        def _on_rollout_end(self) -> None:
            rewards = self.model.rollout_buffer.rewards
            curve.append({"steps": int(self.num_timesteps), "mean_reward": float(np.mean(rewards)), "route_completion": self.completion})
            done = f"{self.num_timesteps} of {s.steps} steps"
            print(f"{done}: mean reward {curve[-1]['mean_reward']:.3f} m per step, route completion {self.completion:.1f} %", file=sys.stderr)
            self.completion = 0.0

    env = make_env(s)
    batch = min(64, s.rollout)
    model = PPO("MultiInputPolicy", env, n_steps=s.rollout, batch_size=batch, n_epochs=4, seed=s.seed, verbose=0, device="cpu")
    model.learn(total_timesteps=s.steps, callback=Curve(), progress_bar=False)
    env.close()
    model.save(out / "ppo.zip")
    tmp = out / "curve.json.tmp"
    tmp.write_text(json.dumps({"settings": asdict(s), "curve": curve}, indent=1))
    os.replace(tmp, out / "curve.json")
    plot(curve, out / "curve.png")
    print(f"wrote {out / 'curve.png'}, {out / 'curve.json'} and {out / 'ppo.zip'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
