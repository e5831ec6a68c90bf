"""The config schema: every field's default, rule, doc and value for old workdirs, in one table.

:data:`FIELDS` declares each leaf of a training config (``experiments/configs/<domain>.py``) as
a :class:`Field`: its dotted path, its default, the rule its value must satisfy, a one-line
doc, and ``since``: the value a workdir saved before the field existed is read with (the value
that reproduces what such a run did), or :data:`ALWAYS` for fields every saved config has.

These are the fields every source shares. A data source declares its own fields, its rate
rule and the values its older configs read in its :class:`pidio_jax.registry.Source`; the
schema asks the registry for the source a config names (:func:`source_of`) and names no source
itself.

- :func:`defaults` gives the defaults of a block (``experiments/configs/common.py`` and
  :func:`pidio_jax.data.get_data_config` build the configs from it). Fields marked
  :data:`PER_SOURCE` take their default from the data source
  (:func:`pidio_jax.data.get_data_config`).
- :func:`validate` checks a config once per run, its source's own fields included, and raises
  one :class:`~pidio_jax.errors.ConfigError` ``config field X=V: must be ...``.
- :func:`upgrade` reads a config dict saved by an older version (a workdir's ``config.json``)
  as the current schema: each missing field is set to its ``since`` value (the source's, where
  it declares one).
- :func:`markdown_table` renders the tables of the fields and of the registered sources
  (``docs/configuration.md``).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import math
from collections.abc import Callable
from typing import Any

from pidio_jax import registry
from pidio_jax.errors import ConfigError

log = logging.getLogger(__name__)


class _Marker:
    def __init__(self, name: str):
        self.name = name

    def __repr__(self) -> str:
        return self.name


#: ``Field.since`` of a field that every saved config has.
ALWAYS = _Marker("ALWAYS")
#: ``Field.default`` of a field whose default depends on the data source.
PER_SOURCE = _Marker("PER_SOURCE")
#: ``Field.default`` of a field set from the config arg (``mode``).
FROM_ARG = _Marker("FROM_ARG")

SCHEDULES = ("constant", "cosine", "exponential")
#: The network's uncertainty output (``model.uncertainty``): none, or a diagonal covariance of
#: each se(3) step (six log standard deviations, :class:`pidio_jax.models.IONet`).
UNCERTAINTIES = ("none", "diagonal")
#: Training losses (``loss``): the geodesic loss with the fixed label Σ, or the Gaussian
#: negative log-likelihood under the predicted Σ (:mod:`pidio_jax.losses`).
LOSSES = ("geodesic", "nll")
CALIB_OPTIMIZERS = ("adam", "gauss_newton")
#: The parameter presets of the ``filter`` block (``filter.preset``): the names of
#: :data:`pidio_jax.filter.PRESETS` (the schema sits below the filter in the module layers; a
#: test keeps the two equal).
FILTER_PRESETS = ("mems", "driving", "handheld", "aggressive")
#: The noise and initial-state fields of the ``filter`` block, with their units: the fields of
#: :class:`pidio_jax.filter.FilterParams` (a test keeps the two equal). The densities and
#: random walks must be >= 0, the initial sigmas (``init_*``) > 0.
FILTER_FIELDS = (
    ("gyro_noise_density", "rad/s/sqrt(Hz)"), ("acc_noise_density", "m/s^2/sqrt(Hz)"),
    ("gyro_bias_rw", "rad/s^2/sqrt(Hz)"), ("acc_bias_rw", "m/s^3/sqrt(Hz)"),
    ("init_rot_sigma", "rad"), ("init_tilt_sigma", "rad"), ("init_vel_sigma", "m/s"),
    ("init_pos_sigma", "m"), ("init_gyro_bias_sigma", "rad/s"),
    ("init_acc_bias_sigma", "m/s^2"),
)
#: Blocks that configs saved before them lack (dotted paths for nested ones): :func:`upgrade`
#: adds them (empty), where their enclosing block is present, before it sets their fields'
#: ``since`` values.
ADDED_BLOCKS = ("filter", "data.randomize")
#: Where a run started from another workdir (``init_from_normalization``) takes its
#: input/output normalisation: the source checkpoint's, or this run's training data's.
INIT_NORMALIZATIONS = ("source", "data")
DATA_DOMAINS = ("driving", "handheld", "aggressive", "mav")
#: Input modes: raw IMU windows (IO-Net) or the PI features of one method (PI-Net).
MODES = ("raw", "forster", "accurate")
#: Duration scale of each named synthetic size (``data.size``; a positive number is a scale).
SIZE_SCALES = {"full": 1.0, "medium": 0.25, "small": 0.05}
#: Default IMU rate, Hz (``data.rate_hz``; the synthetic design grid is whole 100 Hz samples).
IMU_RATE_HZ = 100
#: Rate of the synthetic truth grid, Hz.
INTERNAL_RATE_HZ = 1000
#: IMU rates of the generated sources (``data.rate_hz``), Hz: the divisors of the 1 kHz truth
#: grid whose 0.1 s odometry step is a whole number of samples (chunk = rate / 10).
RATE_OPTIONS = (10, 20, 50, 100, 200, 250, 500, 1000)
#: Window length and odometry step (one PI chunk, one LSTM step) in seconds: with the default
#: data fields, window = 2 s and chunk = stride_train = 0.1 s and stride_eval = 2 s at the rate
#: ``data.rate_hz`` (200 / 10 / 10 / 200 samples at 100 Hz).
WINDOW_S, STEP_S = 2.0, 0.1
#: Values of the synthetic ``data.intrinsics`` option (device errors simulated or not).
INTRINSICS_OPTIONS = ("none", "device")
#: How a synthetic IMU sample is made from the 1 kHz signal (``data.sampling``): "point" (the
#: instantaneous value at the sample instant, held over the interval) or "average" (the mean
#: over the sample's interval, as an integrating sensor or one with an anti-aliasing filter
#: reports).
SAMPLING_OPTIONS = ("point", "average")

#: Default learning rate of a learned IMU calibration (``optim.calib_lr``;
#: :mod:`pidio_jax.layers`): constant, a tenth of the paper's Adam 1e-3, since the calibration
#: is a handful of parameters that every window's gradient agrees on.
CALIB_LR = 1e-4
#: Default decoupled decay of a learned calibration towards the identity (0: none).
CALIB_WEIGHT_DECAY = 0.0
#: Default weight of the calibration's rotation-consistency term (0: none).
CALIB_ROTATION_WEIGHT = 0.0
#: Default weight of the calibration's velocity-consistency term (0: none).
CALIB_VELOCITY_WEIGHT = 0.0
#: Default of ``optim.calib_sequence_biases``: learn no per-recording bias offsets.
CALIB_SEQUENCE_BIASES = False
#: Default optimizer of a learned calibration.
CALIB_OPTIMIZER = "adam"
#: Default damping of the calibration's Gauss-Newton matrix, times its mean eigenvalue: bounds
#: the step along directions the data do not excite.
CALIB_GN_DAMPING = 1e-4


@dataclasses.dataclass(frozen=True)
class Field:
    """One config field.

    Attributes:
      path: dotted path into the nested config (``"data.val_fraction"``).
      default: the default (:data:`PER_SOURCE`, :data:`FROM_ARG` where it is not one value).
      rule: what a valid value is, as the error message says it ("an integer >= 1").
      check: ``check(value, get) -> bool``; ``get(path)`` reads another field of the config.
        ``None``: any value.
      doc: one line for users.
      since: the value of a config saved before the field existed (a callable gets the whole
        saved dict), or :data:`ALWAYS`.
      optional: the field may be absent (e.g. a field of one data source only).
    """

    path: str
    default: Any
    rule: str
    check: Callable[[Any, Callable[[str], Any]], bool] | None
    doc: str
    since: Any = ALWAYS
    optional: bool = False


# ----------------------------------------------------------------------------------- rules
# ``check(value, get)`` functions of a Field (the public ones are for the sources' own fields)


def int_ge(lo):
    return lambda v, get: not isinstance(v, bool) and int(v) == v and int(v) >= lo


def num_ge(lo):
    return lambda v, get: not isinstance(v, bool) and math.isfinite(float(v)) and float(v) >= lo


def num_gt(lo):
    return lambda v, get: not isinstance(v, bool) and math.isfinite(float(v)) and float(v) > lo


def _in_01(closed_low: bool):
    def ok(v, get):
        f = float(v)
        return not isinstance(v, bool) and (0 <= f if closed_low else 0 < f) and f < 1
    return ok


def one_of(options):
    return lambda v, get: isinstance(v, str) and v in options


def is_bool(v, get):
    return isinstance(v, bool)


def is_str(v, get):
    return isinstance(v, str)


def _pi_off_or(v, get):
    return float(v) == 0 or get("model.pi_layer") is True


def _terms(get):
    return float(get("optim.calib_rotation_weight")) + float(get("optim.calib_velocity_weight"))


def _check_mode(v, get):
    return v in MODES


def _check_source(v, get):
    return source_of(v) is not None


def source_of(name: Any) -> registry.Source | None:
    """The registered source ``name`` (:func:`pidio_jax.registry.find`; a source module is
    found by its name), or None."""
    return registry.find(name)


def _check_size(v, get):
    if isinstance(v, bool):
        return False
    size_scale(v)  # ValueError: not a size
    return True


def size_scale(size) -> float:
    """Duration scale of a synthetic size option: 'full' (1), 'medium' (0.25), 'small' (0.05),
    or a positive float (or its string, e.g. "0.1", for type-safe ConfigDicts).

    Raises:
      ValueError: any other value.
    """
    if isinstance(size, str) and size in SIZE_SCALES:
        return SIZE_SCALES[size]
    try:
        scale = float(size)
    except (TypeError, ValueError):
        scale = float("nan")
    if not scale > 0:
        raise ValueError(
            f"unknown size {size!r}; expected one of {sorted(SIZE_SCALES)} or a positive float"
        )
    return scale


def grid_rate(rate_hz, options: tuple[int, ...] = RATE_OPTIONS) -> int:
    """The IMU rate ``rate_hz`` of a generated source as an int, checked to be one of
    ``options`` (Hz; default :data:`RATE_OPTIONS`).

    Raises:
      ValueError: any other value (a float with an integer value, e.g. 20.0, is accepted).
    """
    try:
        ok = float(rate_hz) == int(rate_hz) and int(rate_hz) in options
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok or isinstance(rate_hz, (bool, str)):
        raise ValueError(
            f"unknown IMU rate {rate_hz!r} Hz; expected one of {options} (divisors of the "
            f"{INTERNAL_RATE_HZ} Hz truth grid with a whole number of samples per 0.1 s)"
        )
    return int(rate_hz)


def _check_data(which):
    def ok(v, get):
        check_data(get("data"))  # raises its own ConfigError naming data.<which>
        return True
    return ok


def _check_splits(v, get):
    return isinstance(v, (list, tuple)) and all(isinstance(s, str) for s in v)


def _check_noise(v, get):
    return hasattr(v, "items") and all(
        not isinstance(x, bool) and math.isfinite(float(x)) and float(x) >= 0
        for x in v.values())


def num_finite(v, get):
    return not isinstance(v, bool) and math.isfinite(float(v))


def _filter_value(positive: bool):
    def check(v, get):
        if v is None:
            return True
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            return False
        return math.isfinite(v) and (v > 0 if positive else v >= 0)
    return check


def _filter_fields() -> tuple[Field, ...]:
    out = [Field("filter.preset", "mems", f"one of {FILTER_PRESETS}", one_of(FILTER_PRESETS),
                 "The error-state EKF's noise and initial-state preset (pidio_jax.filter).",
                 since="mems")]
    for name, unit in FILTER_FIELDS:
        positive = name.startswith("init_")
        out.append(Field(f"filter.{name}", None,
                         f"None or a finite number {'> 0' if positive else '>= 0'}",
                         _filter_value(positive),
                         f"Filter {name.replace('_', ' ')}, {unit} (None: the preset's).",
                         since=None))
    return tuple(out)


def _check_init_from(v, get):
    return isinstance(v, str)


def _saved_source(d: dict) -> registry.Source | None:
    data = d.get("data") if isinstance(d, dict) else None
    return source_of(data.get("source")) if isinstance(data, dict) else None


def _rate_before(d: dict) -> int:
    """``data.rate_hz`` of a config saved before it: the source's fixed rate, 100 Hz for the
    others."""
    source = _saved_source(d)
    return source.rate.default if source is not None and source.rate.kind == "fixed" else 100


FIELDS: tuple[Field, ...] = (
    Field("mode", FROM_ARG, f"one of {MODES}", _check_mode,
          "Input mode: raw (IO-Net) | forster | accurate (PI-Net)."),
    Field("seed", 0, "an integer", lambda v, get: int(v) == v,
          "Seed of the parameter init, the shuffling and the dropout."),
    # ---- data (pidio_jax.data.get_data_config)
    Field("data.source", PER_SOURCE,
          "a registered source (see Sources) or the module name of one", _check_source,
          "Data source (the config file's)."),
    Field("data.root", PER_SOURCE, "a string", is_str,
          "Dataset root of a source that reads files (default: its root variable, see Sources)."),
    Field("data.rate_hz", PER_SOURCE, "see pidio_jax.schema.check_rate",
          _check_data("rate"), "IMU rate, Hz (the source's rate rule, see Sources).",
          since=_rate_before),
    Field("data.window", PER_SOURCE, "an integer >= 1", int_ge(1),
          "Window length in samples (2 s at data.rate_hz unless set)."),
    Field("data.chunk", PER_SOURCE, "a divisor of data.window",
          lambda v, get: int(v) >= 1 and int(get("data.window")) % int(v) == 0,
          "Samples per PI chunk / LSTM step (0.1 s at data.rate_hz unless set)."),
    Field("data.stride_train", PER_SOURCE, "an integer >= 1", int_ge(1),
          "Stride of the training windows, samples (0.1 s unless set)."),
    Field("data.stride_eval", PER_SOURCE, "an integer >= 1", int_ge(1),
          "Stride of the validation / evaluation windows, samples (2 s unless set)."),
    Field("data.size", "full", "one of ('full', 'medium', 'small') or a number > 0",
          _check_size, "Synthetic durations: full | medium (1/4) | small (1/20) | a scale."),
    Field("data.seed", 0, "an integer >= 0", int_ge(0), "Synthetic generation seed."),
    Field("data.intrinsics", "none", "see pidio_jax.schema.check_intrinsics",
          _check_data("intrinsics"),
          "Synthetic device errors: none | device (real sources: none).", since="none"),
    Field("data.sampling", "point", "see pidio_jax.schema.check_sampling",
          _check_data("sampling"),
          "Synthetic IMU samples: point | average (real sources: point).", since="point"),
    Field("data.val_fraction", 0.1, "a number in (0, 1)", _in_01(False),
          "Tail fraction of each training sequence held out for validation."),
    Field("data.cache_dir", PER_SOURCE, "a string", is_str,
          "Cache folder ('' disables); default $PIDIO_CACHE or ~/.cache/pidio_jax."),
    Field("data.gap_threshold", 0.1, "a finite number > 0", num_gt(0),
          "Sources split at IMU time gaps: a recording is split at gaps longer than this, s."),
    Field("data.max_bridge_s", 0.2, "a finite number >= 0", num_ge(0),
          "Sources with truth dropouts: dropouts up to this long (s) are bridged by "
          "interpolation, longer ones split the recording; 0: split at each.",
          since=0.2),
    Field("data.splits.val", (), "a list or tuple of sequence ids", _check_splits,
          "Validation sequence ids (empty: the val_fraction tails)."),
    Field("data.splits.train", PER_SOURCE, "a list or tuple of sequence ids", _check_splits,
          "Training sequence ids (a source may take empty for all that are not test ones)."),
    Field("data.splits.test", PER_SOURCE, "a list or tuple of sequence ids", _check_splits,
          "Test sequence ids (the paper's split)."),
    Field("data.domain", PER_SOURCE, f"one of {DATA_DOMAINS}", one_of(DATA_DOMAINS),
          "Motion domain of the source: driving | handheld | aggressive | mav."),
    Field("data.noise", PER_SOURCE, "a mapping of finite numbers >= 0", _check_noise,
          "Synthetic sensor model (pidio_jax.data.sensors.SensorNoise fields)."),
    # ---- model
    Field("model.hidden", 128, "an integer >= 1", lambda v, get: int(v) >= 1,
          "bi-LSTM units per direction."),
    Field("model.dropout", 0.25, "in [0, 1)", lambda v, get: 0 <= float(v) < 1,
          "Dropout before the FC head."),
    Field("model.fc_features", (128,), "a tuple of widths >= 1",
          lambda v, get: all(int(f) >= 1 for f in v), "Hidden widths of the FC head."),
    Field("model.unroll", 1, "an integer >= 1", lambda v, get: int(v) >= 1,
          "LSTM scan unroll (speed only)."),
    Field("model.pi_layer", False,
          "True or False, and False in mode 'raw' (the end-to-end PI-Net needs mode "
          "'forster' or 'accurate')",
          lambda v, get: isinstance(v, bool) and (not v or get("mode") != "raw"),
          "End-to-end PI-Net: PI features and a learned IMU calibration inside the model.",
          since=False),
    Field("model.uncertainty", "none", f"one of {UNCERTAINTIES}", one_of(UNCERTAINTIES),
          "Covariance head: none | diagonal (six log std devs per step, m and rad).",
          since="none"),
    # ---- optim
    Field("optim.lr", 1e-3, "a finite number > 0", num_gt(0), "Adam learning rate."),
    Field("optim.schedule", "constant", f"one of {SCHEDULES}", one_of(SCHEDULES),
          "Learning-rate schedule."),
    Field("optim.warmup_steps", 0, "an integer >= 0", lambda v, get: int(v) >= 0,
          "Linear warm-up steps."),
    Field("optim.clip_norm", 0.0, "a number >= 0 (0: no clipping)",
          lambda v, get: float(v) >= 0, "Global gradient-norm clipping (0: none)."),
    Field("optim.b1", 0.9, "a number in [0, 1)", _in_01(True), "Adam beta1."),
    Field("optim.b2", 0.999, "a number in [0, 1)", _in_01(True), "Adam beta2."),
    Field("optim.decay", 0.1, "a finite number > 0", num_gt(0),
          "Exponential schedule: the factor over the run."),
    Field("optim.calib_lr", CALIB_LR, "a finite number > 0", num_gt(0),
          "Learned calibration's constant Adam rate (model.pi_layer).", since=CALIB_LR),
    Field("optim.calib_weight_decay", CALIB_WEIGHT_DECAY,
          "a finite number >= 0 (0: no decay towards the identity calibration)", num_ge(0),
          "Learned calibration's decoupled decay towards the identity.",
          since=CALIB_WEIGHT_DECAY),
    Field("optim.calib_rotation_weight", CALIB_ROTATION_WEIGHT,
          "a finite number >= 0, and 0 unless model.pi_layer=True (the term ties the layer's "
          "preintegrated rotation to the label's)",
          lambda v, get: num_ge(0)(v, get) and _pi_off_or(v, get),
          "Weight of the rotation-consistency term (0: off).", since=CALIB_ROTATION_WEIGHT),
    Field("optim.calib_velocity_weight", CALIB_VELOCITY_WEIGHT,
          "a finite number >= 0, and 0 unless model.pi_layer=True (the term ties the layer's "
          "preintegrated velocity and position changes to the truth's)",
          lambda v, get: num_ge(0)(v, get) and _pi_off_or(v, get),
          "Weight of the velocity-consistency term (0: off).", since=CALIB_VELOCITY_WEIGHT),
    Field("optim.calib_sequence_biases", CALIB_SEQUENCE_BIASES,
          "True or False, and False unless model.pi_layer=True and a consistency term is on "
          "(optim.calib_rotation_weight or optim.calib_velocity_weight > 0): the offsets enter "
          "those terms only",
          lambda v, get: isinstance(v, bool) and (
              not v or (get("model.pi_layer") is True and _terms(get) > 0)),
          "Learn one gyro and accelerometer bias offset per training recording.",
          since=CALIB_SEQUENCE_BIASES),
    Field("optim.calib_optimizer", CALIB_OPTIMIZER,
          f"one of {CALIB_OPTIMIZERS}; 'gauss_newton' needs model.pi_layer=True, a consistency "
          "term (optim.calib_rotation_weight or optim.calib_velocity_weight > 0) and "
          "optim.calib_lr <= 1 (the fraction of the Gauss-Newton step per update)",
          lambda v, get: v in CALIB_OPTIMIZERS and (v == "adam" or (
              get("model.pi_layer") is True and _terms(get) > 0
              and float(get("optim.calib_lr")) <= 1)),
          "Learned calibration's optimizer: adam | gauss_newton.", since=CALIB_OPTIMIZER),
    Field("optim.calib_gn_damping", CALIB_GN_DAMPING,
          "a finite number > 0 (times the mean eigenvalue)", num_gt(0),
          "Damping of the Gauss-Newton matrix, times its mean eigenvalue.",
          since=CALIB_GN_DAMPING),
    # ---- run
    Field("batch_size", 64, "an integer >= 1", lambda v, get: int(v) >= 1,
          "Windows per training batch."),
    Field("eval_batch_size", 256, "an integer >= 1", lambda v, get: int(v) >= 1,
          "Windows per validation / evaluation batch."),
    Field("num_epochs", 100, "an integer >= 0", lambda v, get: int(v) >= 0, "Epochs."),
    Field("early_stopping_patience", 0, "an integer >= 0 (0: no early stopping)", int_ge(0),
          "Stop after this many epochs without a lower validation loss (0: never).", since=0),
    Field("max_train_windows", -1, "an integer (<= 0: no limit)", lambda v, get: int(v) == v,
          "A deterministic random subset of this many training windows (<= 0: all)."),
    Field("max_val_windows", -1, "an integer (<= 0: no limit)", lambda v, get: int(v) == v,
          "The same for the validation windows."),
    Field("sigma_floor", 0.1, "a number >= 0", lambda v, get: float(v) >= 0,
          "Loss covariance floor, a fraction of each block's mean variance (0: plain)."),
    Field("loss", "geodesic", f"one of {LOSSES}; 'nll' needs model.uncertainty='diagonal'",
          lambda v, get: v in LOSSES and (v == "geodesic"
                                          or get("model.uncertainty") == "diagonal"),
          "Training loss: geodesic (fixed Σ) | nll (the predicted Σ's likelihood).",
          since="geodesic"),
    Field("nll_warmup_epochs", 0, "an integer >= 0", int_ge(0),
          "With loss nll: epochs of the geodesic loss first.", since=0),
    Field("log_every_steps", 50, "an integer >= 1", lambda v, get: int(v) >= 1,
          "Console / metrics.jsonl logging period, steps."),
    Field("stop_after_steps", -1, "an integer (<= 0: no limit)", lambda v, get: int(v) == v,
          "Stop after this many global steps (<= 0: never)."),
    Field("allow_config_change", False, "True or False", is_bool,
          "Resume a workdir whose saved config differs (the old one kept as config.<n>.json)."),
    Field("eval_checkpoint", "best", "'best', 'latest' or a step number",
          lambda v, get: v in ("best", "latest") or str(v).isdigit(),
          "The checkpoint experiments.evaluate loads."),
    Field("init_from", "", "a string (a workdir, optionally suffixed :best, :latest or :N)",
          _check_init_from,
          "Initialise the network from another workdir's checkpoint ('': from scratch).",
          since=""),
    Field("init_from_normalization", "source", f"one of {INIT_NORMALIZATIONS}",
          one_of(INIT_NORMALIZATIONS),
          "With init_from: the input/output normalisation of the source, or of this data.",
          since="source"),
    *_filter_fields(),
)

BY_PATH = {f.path: f for f in FIELDS}
#: {path: value for configs saved before the field} (callables get the whole saved dict) of
#: the fields every source shares; :func:`source_added` gives a source's.
ADDED_FIELDS = {f.path: f.since for f in FIELDS if f.since is not ALWAYS}


def fields_of(source: registry.Source | None) -> tuple[Field, ...]:
    """The fields of a config of ``source``: :data:`FIELDS` with the source's own fields after
    the shared data fields (None: :data:`FIELDS`)."""
    own = tuple(source.fields) if source is not None else ()
    last = max(i for i, f in enumerate(FIELDS) if f.path.startswith("data."))
    return FIELDS[:last + 1] + own + FIELDS[last + 1:]


def source_added(source: registry.Source | None) -> dict:
    """{path: value for configs saved before the field} of a config of ``source``:
    :data:`ADDED_FIELDS`, the source's values for shared fields (:attr:`Source.since
    <pidio_jax.registry.Source.since>`) and its own fields' ``since``."""
    out = dict(ADDED_FIELDS)
    if source is not None:
        out.update(source.since)
        out.update({f.path: f.since for f in source.fields if f.since is not ALWAYS})
    return out


def defaults(prefix: str = "") -> dict:
    """The declared defaults of the fields directly under ``prefix`` ("" top level, "data",
    "model", "optim"), in declaration order; :data:`PER_SOURCE` / :data:`FROM_ARG` fields and
    nested blocks are left out."""
    out = {}
    head = prefix + "." if prefix else ""
    for f in FIELDS:
        if not f.path.startswith(head):
            continue
        rest = f.path[len(head):]
        if "." in rest or f.default in (PER_SOURCE, FROM_ARG):
            continue
        out[rest] = f.default
    return out


def _getter(config) -> Callable[[str], Any]:
    def get(path):
        node = config
        for p in path.split("."):
            if not hasattr(node, "keys") or p not in node:
                raise ConfigError(f"config field {path!r} is missing")
            node = node[p]
        return node
    return get


def _present(config, path) -> bool:
    try:
        _getter(config)(path)
    except ConfigError:
        return False
    return True


def validate(config) -> None:
    """Checks every field of a training config against :data:`FIELDS` and the fields of its
    source (:func:`fields_of`).

    Args:
      config: an ``ml_collections.ConfigDict`` of ``experiments/configs/<domain>.py``.

    Raises:
      ConfigError: ``the config has no field 'X' ...`` for a field none of them declares, ``config
        field X=V: must be <rule>, not a string`` for a string where the field's default is a
        number (both: a hand-edited config.json), ``config field X=V: must be <rule>`` for the
        first field that breaks its rule, or ``config field 'X' is missing`` for a required
        field that is absent.
    """
    import ml_collections

    if not isinstance(config, ml_collections.ConfigDict):
        raise ConfigError(f"expected an ml_collections.ConfigDict, got {type(config).__name__}")
    get = _getter(config)
    source = source_of(config.data.get("source")) if _present(config, "data") else None
    if source is not None:  # an unknown source is named by its own field's rule
        _check_known(config, fields_of(source))
    for f in fields_of(source):
        if not _present(config, f.path):
            if f.optional or f.since is not ALWAYS:
                continue
            get(f.path)  # raises "missing"
        value = get(f.path)
        if f.check is None:
            continue
        try:
            good = f.check(value, get)
        except (TypeError, ValueError):
            good = False
        if not good:
            raise ConfigError(f"config field {f.path}={value!r}: must be {f.rule}")


def _check_known(config, fields: tuple[Field, ...], prefix: str = "") -> None:
    """Refuses a field of ``config`` that is none of ``fields`` (nor a block holding some), and
    a string where a field's default is a number (a config.json edited by hand)."""
    by_path = {f.path: f for f in fields}
    for key, value in config.items():
        path = prefix + str(key)
        f = by_path.get(path)
        if f is not None:
            numeric = isinstance(f.default, (int, float)) and not isinstance(f.default, bool)
            if numeric and isinstance(value, str):
                raise ConfigError(f"config field {path}={value!r}: must be {f.rule}, not a "
                                  "string")
            continue
        if hasattr(value, "items") and any(p.startswith(path + ".") for p in by_path):
            _check_known(value, fields, path + ".")
            continue
        raise ConfigError(f"the config has no field {path!r} (a field of no version of the "
                          "config; see docs/configuration.md)")


def upgrade(config_dict: dict, added: dict | None = None) -> dict:
    """A saved config dict read as the current schema.

    It stays although every committed ``results/*/config.json`` holds every field (they were
    rewritten once by ``python -m experiments.migrate_results``): a workdir a user trained keeps
    resuming, evaluating and serving ``init_from`` after a field is added, without a migration
    step, and the value that reproduces an older run is declared once, as the field's
    ``since``, beside its default and rule.

    Args:
      config_dict: a config as saved in a workdir's ``config.json`` (nested dicts).
      added: {dotted path: value or callable(config_dict)} (default: :func:`source_added` of
        the saved config's source).

    Returns:
      A copy with each missing added field set to its value for configs saved before it. The
      dicts along a path are copied, never modified; a block of :data:`ADDED_BLOCKS` that is
      absent is added empty first; any other path whose enclosing dict is absent (or not a
      dict) is left out.
    """
    out = dict(config_dict)
    if added is None:
        added = source_added(_saved_source(config_dict))
    for block in ADDED_BLOCKS:
        if not any(p.startswith(block + ".") for p in added):
            continue
        *parents, last = block.split(".")
        node = _copied_parent(out, parents)
        if node is not None and last not in node:
            node[last] = {}
    for path, value in added.items():
        *parents, last = path.split(".")
        node = _copied_parent(out, parents)
        if node is not None and last not in node:
            node[last] = value(config_dict) if callable(value) else value
    return out


def _copied_parent(out: dict, parents: list[str]) -> dict | None:
    """The dict at ``parents`` inside ``out``, each dict along the path replaced by a copy
    (so the caller's config is never modified); None where one is absent or not a dict."""
    node = out
    for p in parents:
        if not isinstance(node.get(p), dict):
            return None
        node[p] = dict(node[p])
        node = node[p]
    return node


def check_data(data_cfg) -> None:
    """The source-dependent checks of a data block (:func:`check_rate`,
    :func:`check_intrinsics`, :func:`check_sampling`), run once per distinct block: :func:`validate`
    and :func:`pidio_jax.data.load_splits` both call it, and its warnings are logged once.

    Raises:
      ConfigError: naming ``data.rate_hz``, ``data.intrinsics`` or ``data.sampling``.
    """
    text = json.dumps(data_cfg.to_dict() if hasattr(data_cfg, "to_dict") else dict(data_cfg),
                      sort_keys=True, default=repr)
    _check_data_json(text)


@functools.lru_cache(maxsize=64)
def _check_data_json(text: str) -> None:
    """Runs the data block's source-dependent checks once per distinct block (their warnings
    are logged once per run)."""
    import ml_collections

    d = ml_collections.ConfigDict(json.loads(text))
    check_rate(d)
    check_intrinsics(d)
    check_sampling(d)


# ------------------------------------------------------------------- the data block


def _generated_option(data_cfg, field: str, options: tuple, what: str) -> str:
    """The checked ``data.<field>`` of a generated-data option: one of ``options`` (the first,
    its default, when the field is absent, as in configs saved before it existed), and the
    default for a source that reads files, which are what they are (``what`` they simulate)."""
    default = options[0]
    value = data_cfg.get(field, default)
    if not isinstance(value, str) or value not in options:
        raise ConfigError(f"config field data.{field}={value!r}: must be one of {options}")
    src = data_cfg.get("source", "")
    source = source_of(src)
    if value != default and not (source is not None and source.synthetic):
        raise ConfigError(
            f"config field data.{field}={value!r}: only the synthetic sources simulate {what}; "
            f"data source {src!r} is a real recording, use data.{field}={default!r}")
    return value


def check_intrinsics(data_cfg: Any) -> str:
    """The checked ``data.intrinsics`` of a data config ("none" when the field is absent).

    Raises:
      ConfigError: the value is not one of :data:`pidio_jax.data.INTRINSICS_OPTIONS`,
        or it is "device" for a source that is not synthetic (device errors are simulated
        only).
    """
    return _generated_option(data_cfg, "intrinsics", INTRINSICS_OPTIONS, "device errors")


def check_sampling(data_cfg: Any) -> str:
    """The checked ``data.sampling`` of a data config ("point" when the field is absent).

    Raises:
      ConfigError: the value is not one of :data:`pidio_jax.data.SAMPLING_OPTIONS`,
        or it is "average" for a source that is not synthetic.
    """
    return _generated_option(data_cfg, "sampling", SAMPLING_OPTIONS, "the sampling")


def check_rate(data_cfg: Any) -> int:
    """The checked ``data.rate_hz`` of a data config, by its source's rate rule
    (:class:`pidio_jax.registry.Rate`; when the field is absent, as in configs saved before it
    existed: the source's rate before the option, its fixed rate or 100 Hz).

    Logs a warning when ``data.chunk`` is not one 0.1 s step at the rate (e.g. a chunk of 10
    at 20 Hz, set explicitly or from a config built without the rate references).

    Raises:
      ConfigError: the source is unknown; a grid source's rate is not one of its grid
        (:data:`RATE_OPTIONS`), a fixed-rate source's is not the rate of its files (they are
        not resampled), or a measured rate is not a whole number of Hz (it is measured when the
        source's files load).
    """
    src = data_cfg.get("source", "")
    source = source_of(src)
    if source is None:
        raise ConfigError(f"config field data.source={src!r}: must be "
                          f"{BY_PATH['data.source'].rule} (registered: {registry.names()})")
    rule = source.rate
    native = rule.default if rule.kind == "fixed" else IMU_RATE_HZ
    value = data_cfg.get("rate_hz", native)
    if rule.kind == "measured":
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ConfigError(
                f"config field data.rate_hz={value!r}: must be a whole number of Hz >= 1 (the "
                f"rate measured from the files, set when data source {src!r} is loaded)")
        rate = int(value)
    elif rule.kind == "grid":
        try:
            rate = grid_rate(value, rule.options)
        except ValueError:
            raise ConfigError(
                f"config field data.rate_hz={value!r}: must be one of {rule.options} "
                f"(Hz; divisors of the {INTERNAL_RATE_HZ} Hz truth grid with a whole "
                "number of samples per 0.1 s step)"
            ) from None
    elif isinstance(value, bool) or value != native:
        raise ConfigError(
            f"config field data.rate_hz={value!r}: data source {src!r} is a real recording at "
            f"{native} Hz and is not resampled; use data.rate_hz={native} (other rates: the "
            "synthetic sources)"
        )
    else:
        rate = int(native)
    chunk = data_cfg.get("chunk", None)
    if chunk is not None and abs(int(chunk) - rate * STEP_S) > 1e-9:
        log.warning("data.chunk=%s is %.3g s at data.rate_hz=%s (the default is one 0.1 s step, "
                    "chunk=%g); window=%s is %.3g s", chunk, int(chunk) / rate, rate,
                    rate * STEP_S, data_cfg.get("window", None),
                    int(data_cfg.get("window", 0)) / rate)
    return rate


def _fmt(value) -> str:
    if value is PER_SOURCE:
        return "per source"
    if value is FROM_ARG:
        return "config arg"
    if value is ALWAYS:
        return ""
    if callable(value):
        text = " ".join((value.__doc__ or "computed").split())
        return text.split(":", 1)[-1].split(";")[0].strip().rstrip(".")
    return f"`{value!r}`"


def _row(cells) -> str:
    return "| " + " | ".join(str(c).replace("|", "\\|") for c in cells) + " |"


def markdown_table() -> str:
    """The tables in markdown: the fields every source shares (path, default, rule, value for
    older workdirs, doc), the registered sources (name, domain, rate rule, root variable,
    generated or not, their values for older workdirs, their own fields) and the sources' own
    fields."""
    rows = ["| field | default | must be | older workdirs | meaning |",
            "|---|---|---|---|---|"]
    for f in FIELDS:
        rows.append(_row((f"`{f.path}`", _fmt(f.default), f.rule, _fmt(f.since), f.doc)))
    rows += ["", "Sources (`data.source`; `pidio_jax.registry.REGISTRY`):", "",
             "| source | domain | `data.rate_hz` | root variable | synthetic | older workdirs "
             "| own fields |", "|---|---|---|---|---|---|---|"]
    own = []
    for src in registry.REGISTRY.values():
        since = ", ".join(f"`{k}={v!r}`" for k, v in src.since.items())
        rows.append(_row((f"`{src.name}`", src.domain, src.rate.describe(),
                          f"`{src.root_env}`" if src.root_env else "", "yes" * src.synthetic,
                          since, ", ".join(f"`{f.path}`" for f in src.fields))))
        for f in src.fields:  # a field several sources share is one row naming them all
            shared = [names for g, names in own if g is f]
            if shared:
                shared[0].append(src.name)
            else:
                own.append((f, [src.name]))
    rows += ["", "The sources' own fields (in the configs of that source only):", "",
             "| field | source | default | must be | older workdirs | meaning |",
             "|---|---|---|---|---|---|"]
    for f, names in own:
        rows.append(_row((f"`{f.path}`", ", ".join(f"`{n}`" for n in names), _fmt(f.default),
                          f.rule, _fmt(f.since), f.doc)))
    return "\n".join(rows) + "\n"
