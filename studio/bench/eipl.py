"""EIPL's own SARNN training loop, timed for `studio bench policy --eipl DIR` beside ours:
same machine, same run, same data shape, same threads.

``DIR`` is a checkout of https://github.com/ogata-lab/eipl (MIT; not on the package registries,
and its package imports OpenCV: ``pip install opencv-python-headless``). Nothing of it is copied
here: its ``SARNN`` and its tutorial's ``fullBPTTtrainer`` are imported from the checkout and
timed as its tutorial runs them (``rec_dim`` 50, ``k_dim`` 5, batch 5, Adam, loss weights
0.1 / 1.0 / 0.1), on the shape `studio bench policy` trains on: 9 sequences × 260 steps of
64×64 RGB images with 28 joint channels (seeded random arrays; EIPL's dataset class, which
needs torchvision for its augmentation, is replaced by plain tensors: what is timed is its
trainer's ``process_epoch``). Inference: one step of its SARNN at batch 1, the recurrent state
carried, as a closed loop steps it.
"""

from __future__ import annotations

import importlib.util
import statistics
import sys
import time
from pathlib import Path

import numpy as np

TUTORIAL_TRAINER = Path("eipl/tutorials/airec/sarnn/libs/fullBPTT.py")
SEQUENCES, STEPS, JOINTS, IMAGE_PX = 9, 260, 28, 64
BATCH, REC_DIM, K_DIM = 5, 50, 5
LOSS_WEIGHTS = [0.1, 1.0, 0.1]


class EiplNotFound(ValueError):
    """The folder given is not an EIPL checkout, or its package does not import here."""


def load_eipl(checkout: Path):
    """EIPL's SARNN class and its tutorial trainer class, imported from a checkout."""
    if not (checkout / "eipl" / "model" / "SARNN.py").is_file() or not (checkout / TUTORIAL_TRAINER).is_file():
        raise EiplNotFound(f"{checkout} is not a checkout of ogata-lab/eipl (no eipl/model/SARNN.py or "
                           f"{TUTORIAL_TRAINER})")
    sys.path.insert(0, str(checkout))
    try:
        from eipl.model import SARNN
    except ImportError as exc:
        raise EiplNotFound(f"EIPL's package does not import here ({exc}); it needs opencv-python-headless") from None
    spec = importlib.util.spec_from_file_location("eipl_fullBPTT", checkout / TUTORIAL_TRAINER)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return SARNN, module.fullBPTTtrainer


def _batches(seed: int):
    import torch

    rng = np.random.default_rng(seed)
    images = torch.from_numpy(rng.random((SEQUENCES, STEPS, 3, IMAGE_PX, IMAGE_PX), dtype=np.float32))
    joints = torch.from_numpy(rng.random((SEQUENCES, STEPS, JOINTS), dtype=np.float32))
    return [((images[i:i + BATCH], joints[i:i + BATCH]), (images[i:i + BATCH], joints[i:i + BATCH]))
            for i in range(0, SEQUENCES, BATCH)]


def time_eipl(eipl: tuple, epochs: int, seed: int, threads: int) -> dict:
    """EIPL's epoch (median of ``epochs`` after a warm-up) and step times with ``threads`` threads;
    ``eipl`` is what :func:`load_eipl` returned."""
    import torch

    torch.set_num_threads(threads)
    SARNN, Trainer = eipl
    torch.manual_seed(seed)
    model = SARNN(rec_dim=REC_DIM, joint_dim=JOINTS, k_dim=K_DIM, heatmap_size=0.1, temperature=1e-4)
    trainer = Trainer(model, torch.optim.Adam(model.parameters(), eps=1e-07), loss_weights=LOSS_WEIGHTS)
    data = _batches(seed)
    trainer.process_epoch(data)  # warm-up
    epoch_s = []
    for _ in range(epochs):
        t0 = time.perf_counter()
        trainer.process_epoch(data)
        epoch_s.append(time.perf_counter() - t0)
    model.eval()
    image, joint = data[0][0][0][:1], data[0][0][1][:1]
    step_ms, state = [], None
    with torch.inference_mode():
        for t in range(220):
            t0 = time.perf_counter()
            *_, state = model(image[:, t % STEPS], joint[:, t % STEPS], state)
            if t >= 20:
                step_ms.append((time.perf_counter() - t0) * 1000.0)
    return {"epoch_s": round(statistics.median(epoch_s), 3), "epochs_s": [round(s, 3) for s in epoch_s],
            "infer_ms_p50": round(float(np.percentile(step_ms, 50)), 3),
            "infer_ms_p99": round(float(np.percentile(step_ms, 99)), 3),
            "params": int(sum(p.numel() for p in model.parameters())), "batch": BATCH, "threads": threads}
