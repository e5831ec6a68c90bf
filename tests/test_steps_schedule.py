"""The learning rate of ``steps.make_optimizer`` with a warm-up, against the formulas
computed here with ``math``: a linear warm-up from 0 to ``optim.lr`` over ``optim.warmup_steps``
steps, then the decay over the remaining steps only (cosine to ``alpha = 0.01`` of the rate, or
exponential to ``optim.decay`` of it), checked at every step and at the last step of the run,
both on the returned schedule and on the Adam updates the optimizer applies."""

import math

import jax.numpy as jnp
import numpy as np
import pytest
from helpers import tiny_config

from pidio_jax import steps

LR, WARMUP, TOTAL = 1e-3, 4, 20


def expected_lr(schedule: str, step: int, decay: float = 0.1) -> float:
    """The learning rate of update ``step`` (0-based) of a run of TOTAL steps, by hand."""
    if step < WARMUP:
        return LR * step / WARMUP
    u = (step - WARMUP) / (TOTAL - WARMUP)  # the decay runs over the steps after the warm-up
    if schedule == "cosine":
        return LR * (0.01 + 0.99 * 0.5 * (1.0 + math.cos(math.pi * u)))
    return LR * decay ** u


def _optim(schedule, decay=0.1):
    o = tiny_config().optim
    o.lr, o.schedule, o.warmup_steps, o.decay, o.clip_norm = LR, schedule, WARMUP, decay, 0.0
    return o


@pytest.mark.parametrize("schedule", ["cosine", "exponential"])
def test_warmup_then_decay_over_the_remaining_steps(schedule):
    tx, sched = steps.make_optimizer(_optim(schedule), TOTAL)
    want = [expected_lr(schedule, s) for s in range(TOTAL + 1)]
    got = [float(sched(s)) for s in range(TOTAL + 1)]
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-12)
    # the last update of the run, and the end: the decay's floor exactly
    last = {"cosine": LR * (0.01 + 0.99 * 0.5 * (1.0 - math.cos(math.pi / 16))),
            "exponential": LR * 0.1 ** (15 / 16)}[schedule]
    assert float(sched(TOTAL - 1)) == pytest.approx(last, rel=1e-6)
    assert float(sched(TOTAL)) == pytest.approx(LR * (0.01 if schedule == "cosine" else 0.1),
                                                rel=1e-6)
    assert float(sched(WARMUP)) == pytest.approx(LR, rel=1e-6)
    # the optimizer applies it: with a constant gradient Adam's bias-corrected step is the
    # learning rate itself (m_hat = g, sqrt(v_hat) = |g|, eps = 1e-8)
    params = jnp.zeros(3)
    state = tx.init(params)
    moves = []
    for _ in range(TOTAL):
        update, state = tx.update(jnp.ones(3), state, params)
        moves.append(-float(update[0]))
    np.testing.assert_allclose(moves, want[:TOTAL], rtol=1e-5, atol=1e-12)
