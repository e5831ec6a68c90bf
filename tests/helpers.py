"""Helpers shared by test modules (import as ``from helpers import ...``)."""

from experiments.configs import synthetic_driving
from pidio_jax import training

# training helpers


def tiny_config(mode="accurate", cache_dir=""):
    """Smaller than ``quick``: 64 windows, hidden 16, 2 epochs of 4 steps."""
    c = synthetic_driving.get_config(f"{mode},quick")
    c.data.size = "small"
    c.data.cache_dir = cache_dir
    c.model.hidden = 16
    c.model.fc_features = (16,)
    c.batch_size = 16
    c.max_train_windows = 64
    c.max_val_windows = 16
    c.num_epochs = 2
    c.log_every_steps = 2
    return c


def handheld_config(cache_dir=""):
    """:func:`tiny_config` on the small handheld domain (finite metrics on every test
    sequence)."""
    from experiments.configs import synthetic_handheld

    cfg = synthetic_handheld.get_config("accurate,quick")
    ref = tiny_config(cache_dir=cache_dir)
    for k in ("model", "batch_size", "max_train_windows", "max_val_windows", "num_epochs",
              "log_every_steps"):
        cfg[k] = ref[k]
    cfg.data.size, cfg.data.cache_dir = "small", cache_dir
    return cfg


def stopped_and_resumed(config, workdir: str, stop_after: int = 6) -> dict:
    """Trains ``config`` into ``workdir`` up to ``stop_after`` steps ("killed"), then reruns the
    same command to the end; returns the resumed run's output."""
    cfg = config.copy_and_resolve_references()
    cfg.stop_after_steps = stop_after
    training.train_and_evaluate(cfg, workdir)
    cfg.stop_after_steps = -1
    return training.train_and_evaluate(cfg, workdir)
