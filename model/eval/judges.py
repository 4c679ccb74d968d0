"""Evaluation judges trained here: style classifier B leave-content-out, and a simple-statistics sanity judge.

The shipped style classifier B is trained on every train-split content, so generated motion of a
content it has seen in every style can be recognised from content-specific cues. The
**leave-content-out** judge removes that shortcut: the evaluated contents are grouped into content
families (side and hand variants together, ``content_family``: ``wave-left-hand`` -> ``wave``, so
no mirrored or one-handed twin leaks in), the families are dealt into ``folds`` (seeded), and for
each fold a classifier B of the shipped architecture and seed is trained, with the aux stage's
batches, loss and optimiser (``train_aux.aux_batch``/``aux_loss``), on the train clips of every
*other* family; a triplet is judged by the model of its content's fold. The **simple-statistics**
judge is a logistic regression (scikit-learn, standardised inputs) on per-clip statistics of joint
heights and speeds (``clip_statistics``: mean and std over time of the 22 joint heights and the 22
joint speeds, 88 numbers); it shows how easy a judge can be (issue 5: it recognises Bandai
dataset-2's styles almost perfectly on a take-based split), and is fitted both on the standard
split and leave-content-out. All training is seeded and runs on the CPU threads given.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch
from torch import nn

from morphostyle.motion.features import FPS, RIC, ROOT_Y, VEL
from morphostyle.motion.skeleton import NUM_JOINTS

STREAM = 97  # step-seed stream of the judges (distinct from the aux stage's 1..4)


def content_family(content: str | None) -> str | None:
    """A content label without its side/hand variant: ``walk-turn-left`` -> ``walk-turn``,
    ``raise-up-both-hands`` -> ``raise-up``, ``wave-right-hand`` -> ``wave``."""
    if content is None:
        return None
    for tok in ("-left", "-right", "-both"):
        i = content.find(tok)
        if i > 0:
            return content[:i]
    return content


def assign_folds(families: list[str], folds: int, seed: int) -> dict[str, int]:
    """Deal the sorted distinct families into ``folds`` groups after a seeded shuffle."""
    fam = sorted(set(families))
    order = np.random.default_rng(seed).permutation(len(fam))
    return {fam[i]: int(k % folds) for k, i in enumerate(order)}


# ------------------------------------------------------------------- simple statistics judge

def clip_statistics(raw: np.ndarray) -> np.ndarray:
    """Raw features (N, 263) -> (88,): mean and std over time of the 22 joint heights (root height,
    then the RIC y of joints 1..21, metres) and of the 22 joint speeds (|local velocity| * fps, m/s)."""
    raw = np.asarray(raw, np.float64)
    heights = np.concatenate([raw[:, ROOT_Y], raw[:, RIC].reshape(len(raw), NUM_JOINTS - 1, 3)[..., 1]], axis=1)
    speeds = np.linalg.norm(raw[:, VEL].reshape(len(raw), NUM_JOINTS, 3), axis=-1) * FPS  # (N, 22)
    return np.concatenate([heights.mean(0), heights.std(0), speeds.mean(0), speeds.std(0)])


class StatsJudge:
    """Logistic regression on ``clip_statistics`` (standardised); ``logits`` gives decision scores
    over all ``num_classes`` labels (labels never seen in training get -inf)."""

    def __init__(self, num_classes: int, c: float = 1.0, max_iter: int = 3000) -> None:
        self.num_classes = num_classes
        self.c = c
        self.max_iter = max_iter
        self.model = None

    def fit(self, stats: np.ndarray, labels: np.ndarray) -> StatsJudge:
        from sklearn.linear_model import LogisticRegression
        from sklearn.pipeline import make_pipeline
        from sklearn.preprocessing import StandardScaler

        self.model = make_pipeline(StandardScaler(), LogisticRegression(C=self.c, max_iter=self.max_iter))
        self.model.fit(np.asarray(stats), np.asarray(labels))
        return self

    def logits(self, stats: np.ndarray) -> np.ndarray:
        scores = self.model.decision_function(np.asarray(stats))  # (N, C_seen) or (N,) for 2 classes
        classes = self.model.classes_
        if scores.ndim == 1:
            scores = np.stack([-scores, scores], axis=1)
        out = np.full((len(scores), self.num_classes), -np.inf)
        out[:, classes] = scores
        return out


# ---------------------------------------------------------------- leave-content-out classifier B

@dataclass(frozen=True)
class JudgeTraining:
    steps: int = 1500  # the aux stage's default for classifier B in the small configuration
    seed: int = 0
    lr_mult: float = 3.0  # classifiers train at 3x the aux lr (as train_aux)
    progress: bool = True


def train_style_judge(data, cfg, device: torch.device, settings: JudgeTraining = JudgeTraining(),
                      desc: str = "classifier B") -> nn.Module:
    """A fresh style classifier B (``cfg.style_clf_b``) trained on ``data`` (a ``WindowData``) with the
    aux stage's batches and loss; returns it in eval mode."""
    from tqdm import tqdm

    from morphostyle.model.checkpoint import build_module
    from morphostyle.model.train.aux import aux_batch, aux_loss
    from morphostyle.model.train.common import seed_step
    from morphostyle.model.train.data import step_rng
    from morphostyle.model.train.optim import build_optimizer, clip_gradients, set_lr

    steps = max(1, settings.steps)
    ocfg = replace(cfg.aux_optim, lr=cfg.aux_optim.lr * settings.lr_mult,
                   warmup_steps=min(cfg.aux_optim.warmup_steps, max(1, steps // 10)))
    torch.manual_seed(settings.seed)
    model = build_module("style_classifier_b", cfg).to(device)
    opt = build_optimizer({"all": model.parameters()}, ocfg)
    empty = torch.zeros(1, 384, device=device)
    for step in tqdm(range(steps), desc=desc, unit="step", disable=not settings.progress, leave=False):
        model.train()
        seed_step(settings.seed, step, STREAM)
        b = aux_batch("style_classifier_b", data, step_rng(settings.seed, step, STREAM), ocfg.batch_size)
        set_lr(opt, step, ocfg, steps)
        opt.zero_grad(set_to_none=True)
        loss, _ = aux_loss("style_classifier_b", model, b, empty, device)
        loss.backward()
        clip_gradients(model.parameters(), ocfg.grad_clip)
        opt.step()
    return model.eval()
