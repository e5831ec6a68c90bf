"""Synthetic handheld domain (OxIOD-like, embedded generator, no downloads).

Launch (from the repo root):

    python -m experiments.train --config=experiments/configs/synthetic_handheld.py:accurate \
        --workdir=/tmp/pidio/handheld_accurate
    python -m experiments.evaluate --workdir=/tmp/pidio/handheld_accurate

The arg is ``<mode>[,quick|,main]`` with mode raw | forster | accurate (see
``experiments/configs/common.py``). Override any field with ``--config.<field>=value``.
"""

from experiments.configs import common

QUICK = {"data.size": "medium"}
MAIN = {
    "data.size": "medium", "num_epochs": 8, "max_train_windows": 4096, "batch_size": 32,
    "max_val_windows": 512, "model.hidden": 64, "model.fc_features": (64,),
}


def get_config(arg: str | None = None):
    return common.build_config("synthetic_handheld", arg, quick_overrides=QUICK,
                               main_overrides=MAIN)
