"""ROS 2 bags as the distributions before Jazzy write them, with no message definitions: a bag
written by rosbags' Writer (metadata version 9, definitions stored) turned into the older
layouts (``metadata.yaml`` rewritten to versions 4 to 8 without ``type_description_hash``; the
sqlite3 database rewritten with the Foxy or Humble tables and no ``message_definitions``; the
mcap file written by rosbags' mcap writer with its schema records left out, channels of schema
id 0, or emptied) reads equal to the same data written with definitions, through the
distribution's standard definitions (``ros_distro``); a type that neither defines is one line
naming the topic and the type; a Humble-layout sqlite3 bag and a Humble-layout mcap bag of a
recording read equal to the EuRoC folder of it, and train, evaluate and predict. The older
layouts are written by the writers of ``tests/helpers.py`` (:func:`helpers.write_old`)."""

import contextlib
import os
import pathlib
from unittest import mock

import numpy as np
import pytest
import recording_fixtures as rf
import yaml
from helpers import (
    mcap_schema_records,
    mcap_schemas,
    old_metadata,
    old_sqlite,
    sqlite_tables,
    write_old,
)

from pidio_jax.data import recordings, rosbag, synthetic
from pidio_jax.data.types import DataFormatError

#: The tests of one more layout of a family whose first layouts run in the fast tier.
SLOW = pytest.mark.slow


@pytest.fixture(scope="module")
def seq():
    """1 s of the handheld domain (the layouts do not depend on the length)."""
    return synthetic.simulate_sequence("handheld", 1.0, rate_hz=100, seed=5)


@pytest.fixture(scope="module")
def want(tmp_path_factory, seq):
    """``want(fmt, truth_type)``: :func:`rosbag.read_bag` of the sequence written as a bag
    of ``fmt`` with its definitions (rosbags' Writer), each written and read once."""
    done = {}

    def get(fmt, truth_type=rf.POSE):
        if (fmt, truth_type) not in done:
            base = tmp_path_factory.mktemp("new") / "bag"
            done[fmt, truth_type] = rosbag.read_bag(rf.write_seq(fmt, base, seq,
                                                                 truth_type=truth_type))
        return done[fmt, truth_type]

    return get


KEYS = ("imu_t_ns", "gyro", "acc", "truth_t_ns", "pos", "quat_xyzw")


def assert_same_streams(got, want):
    for key in KEYS:
        np.testing.assert_array_equal(getattr(got, key), getattr(want, key), err_msg=key)
    assert (got.imu_topic, got.truth_topic) == (want.imu_topic, want.truth_topic)
    assert got.topics == want.topics


# --------------------------------------------------------------------------------------------
# The rewritten bags are what the distributions write
# --------------------------------------------------------------------------------------------
@pytest.mark.slow  # writes eight bags
def test_the_rewritten_bags_store_no_definitions(tmp_path, seq):
    """The layouts the other tests read: rosbags' reader finds no definition in any of them
    (without a default typestore it refuses them, as AnyReader did before), and the written
    bag it came from does store them."""
    from rosbags.highlevel import AnyReader
    from rosbags.highlevel.anyreader import AnyReaderError
    from rosbags.interfaces import MessageDefinitionFormat

    new = rf.write_seq("sqlite3", tmp_path / "new", seq)
    with AnyReader([pathlib.Path(new)]) as r:
        assert {c.msgdef.format for c in r.connections} == {MessageDefinitionFormat.MSG}
    for fmt, kw in (("sqlite3", {"tables": "foxy", "version": 4}),
                    ("sqlite3", {"tables": "humble", "version": 5}),
                    ("mcap", {"schemas": "none", "version": 5})):
        old = write_old(fmt, tmp_path / f"{fmt}_{kw['version']}", seq, **kw)
        with pytest.raises(AnyReaderError, match="no type definitions"):
            with AnyReader([pathlib.Path(old)]):
                pass
        info = yaml.safe_load(open(os.path.join(old, "metadata.yaml")))
        info = info["rosbag2_bagfile_information"]
        assert info["version"] == kw["version"]
        assert all("type_description_hash" not in t["topic_metadata"]
                   for t in info["topics_with_message_count"])
    humble = os.path.join(tmp_path / "sqlite3_5", "sqlite3_5.db3")
    assert sqlite_tables(humble) == {"schema", "metadata", "topics", "messages"}
    assert mcap_schema_records(str(tmp_path / "mcap_5")) == []
    empty = write_old("mcap", tmp_path / "empty", seq, schemas="empty")
    assert mcap_schema_records(empty) == ["", ""]
    assert all(mcap_schema_records(rf.write_seq("mcap", tmp_path / "m", seq)))


# --------------------------------------------------------------------------------------------
# They read equal to the same data written with definitions
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("version, tables", [
    pytest.param(4, "foxy", marks=SLOW), (5, "humble"), pytest.param(6, "humble", marks=SLOW),
    pytest.param(7, "humble", marks=SLOW), pytest.param(8, "humble", marks=SLOW)])
def test_sqlite3_without_definitions(tmp_path, seq, want, version, tables):
    old = write_old("sqlite3", tmp_path / "old", seq, version=version, tables=tables)
    assert_same_streams(rosbag.read_bag(old), want("sqlite3"))


@pytest.mark.parametrize("version, schemas", [
    (5, "none"), *(pytest.param(v, s, marks=SLOW) for v in (4, 5, 6, 7, 8)
                   for s in ("none", "empty") if (v, s) != (5, "none"))])
def test_mcap_without_definitions(tmp_path, seq, want, version, schemas):
    old = write_old("mcap", tmp_path / "old", seq, version=version, schemas=schemas)
    assert_same_streams(rosbag.read_bag(old), want("mcap"))


@pytest.mark.slow  # one more layout per truth type (the default type: the fast tests above)
@pytest.mark.parametrize("fmt", ["sqlite3", "mcap"])
@pytest.mark.parametrize("truth_type", list(rosbag.TRUTH_TYPES))
def test_each_truth_type_without_definitions(tmp_path, seq, want, fmt, truth_type):
    old = write_old(fmt, tmp_path / "old", seq, truth_type=truth_type)
    got = rosbag.read_bag(old)
    assert_same_streams(got, want(fmt, truth_type))
    assert got.topics["/truth"].msgtype == truth_type
    np.testing.assert_array_equal(got.pos, seq.pos)


@pytest.mark.slow  # one bag read through each distribution's definitions
def test_every_distro_reads_a_humble_bag(tmp_path, seq, want):
    """The types the readers take are the same in every distribution."""
    old = write_old("sqlite3", tmp_path / "old", seq)
    for distro in rosbag.ROS_DISTROS:
        assert_same_streams(rosbag.read_bag(old, ros_distro=distro), want("sqlite3"))


def test_the_distros_are_rosbags_stores():
    from rosbags.typesys import Stores

    ros2 = sorted(s.name[5:].lower() for s in Stores if s.name.startswith("ROS2_"))
    assert sorted(rosbag.ROS_DISTROS) == ros2
    assert rosbag.DEFAULT_ROS_DISTRO == "humble"


def test_an_unknown_distro_is_one_line(tmp_path, seq):
    old = write_old("sqlite3", tmp_path / "old", seq)
    for bad in ("noetic", "Humble", "", None):
        with pytest.raises(ValueError) as e:
            rosbag.read_bag(old, ros_distro=bad)
        assert "\n" not in str(e.value) and f"ros_distro={bad!r}" in str(e.value)
        assert "humble" in str(e.value)
    assert rosbag.check_ros_distro("jazzy") == "jazzy"


@pytest.mark.slow  # writes and reads an mcap bag (the fast tier reads two other ones)
def test_a_bag_defining_some_types_takes_the_others_from_the_distro(tmp_path, seq, want):
    """An mcap bag whose IMU channel has a schema and whose truth channel has an empty one (as
    a plugin writes for a type it does not know)."""
    from rosbags.rosbag2 import storage_mcap as m

    write = m.write_schema

    def empty_for_pose(bio, schema):
        write(bio, schema._replace(data="") if "Pose" in schema.name else schema)

    with mock.patch.object(m, "write_schema", empty_for_pose):
        old = rf.write_seq("mcap", tmp_path / "old", seq)
    assert sorted(map(len, mcap_schema_records(old)))[0] == 0
    assert_same_streams(rosbag.read_bag(old), want("mcap"))


@pytest.mark.slow  # writes and reads a bag (the fast tier reads two other ones)
def test_a_non_standard_type_without_definition_is_one_line(tmp_path, seq):
    """A topic of a type neither the bag nor the distribution defines: one line naming the
    topic and the type; the bag still opens and lists it."""
    old = write_old("sqlite3", tmp_path / "old", seq)
    meta_path = os.path.join(old, "metadata.yaml")
    doc = yaml.safe_load(open(meta_path))
    doc["rosbag2_bagfile_information"]["topics_with_message_count"][1]["topic_metadata"][
        "type"] = "my_msgs/msg/Pose"
    yaml.safe_dump(doc, open(meta_path, "w"))
    with rosbag._open(old) as reader:
        with pytest.raises(DataFormatError) as e:
            rosbag.require_types(old, reader, {"/imu": rosbag.IMU_TYPE,
                                               "/truth": "my_msgs/msg/Pose"}, "humble")
    msg = str(e.value)
    assert "\n" not in msg and "topic /truth" in msg and "my_msgs/msg/Pose" in msg, msg
    assert rosbag.list_topics(old)["/truth"].msgtype == "my_msgs/msg/Pose"
    with pytest.raises(DataFormatError, match="no truth topic"):
        rosbag.read_bag(old)  # a type the readers do not take is not a truth topic


# --------------------------------------------------------------------------------------------
# A recording as Humble writes it
# --------------------------------------------------------------------------------------------
def _recording(tmp_path, seed=21):
    """A handheld recording (EuRoC fixture clocks: truth 2 ms after the IMU) as an EuRoC folder,
    a Humble sqlite3 bag and a Humble mcap bag."""
    import real_data_fixtures as rdf

    def args(seed):
        seq = synthetic.simulate_sequence("handheld", 12.0, rate_hz=100, seed=seed)
        t_ns = rf.stamps(seq)
        quat = rdf.matrix_to_quat_xyzw(seq.rot)
        return (t_ns, seq.gyro, seq.acc, t_ns[3:] + 2_000_000, seq.pos[3:], quat[3:])

    root = tmp_path / "recs"
    root.mkdir()
    paths = {"euroc": rf.write("euroc", root / "c_euroc", *args(seed))}
    for fmt, name in (("sqlite3", "a_humble_db3"), ("mcap", "b_humble_mcap")):
        with mcap_schemas("none") if fmt == "mcap" else contextlib.nullcontext():
            paths[fmt] = rf.write(fmt, root / name, *args(seed))
        if fmt == "sqlite3":
            old_sqlite(paths[fmt], "humble")
        old_metadata(paths[fmt], 5)
    return str(root), paths


@pytest.mark.slow  # writes and reads three 12 s recordings
def test_humble_bags_read_equal_to_the_euroc_folder_of_the_recording(tmp_path):
    root, paths = _recording(tmp_path)
    (ref,) = recordings.read_recording(paths["euroc"])
    for fmt in ("sqlite3", "mcap"):
        (got,) = recordings.read_recording(paths[fmt])
        assert got.meta["format"] == "ros2" and len(got) == len(ref) > 1000
        for key in ("t", "gyro", "acc", "rot", "pos"):
            np.testing.assert_array_equal(getattr(got, key), getattr(ref, key), err_msg=key)
        assert got.meta["dropped_outside_truth"] == ref.meta["dropped_outside_truth"]
        assert got.meta["t0_ns"] == ref.meta["t0_ns"]
    assert [f for _, _, f in recordings.list_recordings(root)] == ["ros2", "ros2", "euroc"]


@pytest.mark.slow  # the trained_recordings session fixture trains; predict runs as a command
def test_train_evaluate_predict_on_humble_bags(trained_recordings, tmp_path):
    """The model of the session fixture ``trained_recordings`` (tests/trained.py), trained with
    ``data.ros_distro=humble`` on a folder holding a Humble-layout sqlite3 bag and a
    Humble-layout mcap bag (:func:`helpers.write_old`) beside an EuRoC folder and the other
    layouts: both bags are recordings of its training split (the workdir's data manifest, with
    their samples), it evaluated on the EuRoC folder, and ``experiments.predict`` predicts the
    Humble mcap bag from the command line, with the errors against the bag's truth."""
    import json
    import subprocess
    import sys

    fx = trained_recordings
    work = fx["workdir"]
    assert json.load(open(os.path.join(work, "config.json")))["data"]["ros_distro"] == "humble"
    train = {e["name"]: e for e in json.load(open(os.path.join(
        work, "data_manifest.json")))["splits"]["train"]}
    for name in ("e_humble_db3", "f_humble_mcap"):
        assert train[name]["format"] == "ros2" and train[name]["path"] == name
        # the training split holds the head, the validation split the tail
        assert 0.8 * len(fx["seqs"][name]) < train[name]["samples"] < len(fx["seqs"][name])
    assert list(fx["results"]["sequences"]) == ["g_euroc"]
    assert np.isfinite(fx["results"]["average"]["ate"])
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    p = subprocess.run([sys.executable, "-m", "experiments.predict", f"--workdir={work}",
                        f"--input={fx['paths']['f_humble_mcap']}",
                        f"--out={tmp_path / 'mcap.tum'}"], cwd=here, text=True,
                       env={**os.environ, "JAX_PLATFORMS": "cpu"}, capture_output=True,
                       timeout=900)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "ATE (m)" in p.stdout + p.stderr and os.path.isfile(tmp_path / "mcap.tum")
    rows = np.loadtxt(tmp_path / "mcap.tum")
    assert rows.shape == ((len(fx["seqs"]["f_humble_mcap"]) - 1) // 200 * 20 + 1, 8)


def test_data_ros_distro_is_validated_and_reaches_the_reader(tmp_path, seq, monkeypatch):
    from experiments.configs import recordings as recordings_config
    from pidio_jax import schema
    from pidio_jax.errors import ConfigError

    c = recordings_config.get_config("accurate")
    assert c.data.ros_distro == "humble"
    c.data.rate_hz, c.data.window, c.data.chunk = 100, 200, 10  # as resolve() sets them
    c.data.stride_train, c.data.stride_eval = 10, 200
    schema.validate(c)
    c.data.ros_distro = "noetic"
    with pytest.raises(ConfigError, match="data.ros_distro='noetic'"):
        schema.validate(c)
    c.data.ros_distro = "jazzy"
    schema.validate(c)
    assert recordings.options(c.data)["ros_distro"] == "jazzy"
    del c.data["ros_distro"]  # a config saved before the field: the default
    schema.validate(c)
    assert recordings.options(c.data)["ros_distro"] == "humble"
    seen = []
    read = rosbag.read_bag
    monkeypatch.setattr(rosbag, "read_bag", lambda *a, **kw: seen.append(kw["ros_distro"])
                        or read(*a, **kw))
    old = write_old("sqlite3", tmp_path / "old", seq)
    (r,) = recordings.read_recording(old, ros_distro="iron")
    assert seen == ["iron"] and r.meta["options"]["ros_distro"] == "iron"
    with pytest.raises(ValueError, match="ros_distro='noetic'"):
        recordings.read_recording(old, ros_distro="noetic")
