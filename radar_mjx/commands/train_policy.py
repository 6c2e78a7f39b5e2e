"""`radar-mjx train-policy`: train the graph-diffusion in-context policy (IP-S), resumably.

    radar-mjx train-policy --ckpt-dir runs/policy --time-budget-s 540 --steps 16000
    radar-mjx train-policy --ckpt-dir runs/policy --ship     # ... and install the weights as the default

Each call continues from the newest checkpoint in --ckpt-dir and stops before
--time-budget-s with a checkpoint, so training fits device calls of a few minutes: run the same
command until the summary says "done": true. Needs a GPU for the full model (about an hour of
one H100 for the research note's recipe); `--model tiny` runs on a CPU. See policy/README.md.
"""

from __future__ import annotations

import dataclasses
import os
import shutil

from radar_mjx.errors import UsageError
from radar_mjx.policy.train import TrainConfig


@dataclasses.dataclass
class TrainPolicyConfig(TrainConfig):
    ship: bool = False
    """Also install the weights as the package default (policy/assets/ip_s.npz), used by
    `--executor gnn`. Only when this call finished training ("done": true)."""

    def validate(self) -> None:
        try:
            super().validate()
        except ValueError as e:
            raise UsageError(str(e)) from None


def run(cfg: TrainPolicyConfig) -> dict:
    from radar_mjx.policy import executor, train

    summary = train.train(cfg)
    if cfg.ship:
        if not summary["done"] or not summary.get("weights"):
            summary["shipped"] = None
            summary["ship_skipped"] = "training is not done; run the command again to finish it first"
        else:
            dst = str(executor.DEFAULT_WEIGHTS)
            tmp = dst + ".tmp"
            shutil.copyfile(summary["weights"], tmp)
            os.replace(tmp, dst)
            summary["shipped"] = dst
    return summary
