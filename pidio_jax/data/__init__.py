"""IMU data: one sequence type, synthetic driving/handheld/aggressive domains (at any of
RATE_OPTIONS Hz), KITTI raw, OxIOD and EuRoC readers, the registry of data sources
(``REGISTRY``), windowed datasets with relative-pose labels and PI features (see docs/api.md)."""

from pidio_jax.data import sources
from pidio_jax.data.config import (
    check_window_counts,
    get_data_config,
    load_splits,
    load_windows,
    new_load_state,
    resolve,
    subset,
    take_saved_rate,
    training_arrays,
)
from pidio_jax.data.diagnostics import domain_statistics, dynamic_acceleration
from pidio_jax.data.euroc import find_euroc_sequence, load_euroc, read_euroc_sequence
from pidio_jax.data.kitti import (
    KITTI_NO_EXTRACT,
    KITTI_ODOMETRY_TO_RAW,
    load_kitti_odometry_sequence,
    mercator_poses,
    read_kitti_raw_drive,
    read_kitti_timestamps,
)
from pidio_jax.data.oxiod import (
    estimate_vicon_alignment,
    list_oxiod_sequences,
    load_oxiod,
    oxiod_specific_force,
    read_oxiod_recording,
    read_oxiod_sequence,
    vicon_dropouts,
)
from pidio_jax.data.recordings import list_recordings, read_recording
from pidio_jax.data.sensors import AGGRESSIVE_NOISE, DRIVING_NOISE, HANDHELD_NOISE, SensorNoise
from pidio_jax.data.sources import REGISTRY, Rate, Source
from pidio_jax.data.splits import OXIOD_HANDHELD_TEST
from pidio_jax.data.synthetic import (
    InternalTrajectory,
    generate_domain,
    integrate_exact,
    simulate_sequence,
)
from pidio_jax.data.types import DataFormatError, ImuSequence, WindowInputs, Windows
from pidio_jax.data.windows import (
    batch_iterator,
    chunk_weights,
    label_covariance,
    make_windows,
    preintegration_targets,
    sample_weights,
    sequence_velocity,
    split_validation,
    training_statistics,
    weighted_moments,
)
from pidio_jax.schema import RATE_OPTIONS

#: The names of the package's sources, in registry order (``data.source``; a module that
#: declares its own source is found by its name, :func:`pidio_jax.data.sources.find_module`).
SOURCES = tuple(s.name for m in sources.BUILTIN for s in sources.entries(m))

__all__ = [
    "AGGRESSIVE_NOISE", "DRIVING_NOISE", "HANDHELD_NOISE", "KITTI_NO_EXTRACT",
    "KITTI_ODOMETRY_TO_RAW", "OXIOD_HANDHELD_TEST", "RATE_OPTIONS", "REGISTRY", "SOURCES",
    "DataFormatError", "Rate", "Source",
    "ImuSequence", "InternalTrajectory", "check_window_counts", "load_windows", "new_load_state",
    "resolve", "subset", "take_saved_rate",
    "list_recordings", "read_recording",
    "training_arrays",
    "SensorNoise", "Windows", "batch_iterator", "domain_statistics", "dynamic_acceleration",
    "generate_domain", "get_data_config", "integrate_exact", "label_covariance",
    "list_oxiod_sequences", "load_kitti_odometry_sequence", "load_oxiod", "load_splits",
    "make_windows", "mercator_poses", "preintegration_targets", "sequence_velocity",
    "oxiod_specific_force", "read_kitti_raw_drive",
    "read_kitti_timestamps", "read_oxiod_recording", "read_oxiod_sequence", "simulate_sequence",
    "split_validation", "estimate_vicon_alignment", "vicon_dropouts", "find_euroc_sequence",
    "load_euroc", "read_euroc_sequence", "WindowInputs", "chunk_weights", "sample_weights",
    "training_statistics", "weighted_moments",
]
