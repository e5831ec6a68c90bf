"""ROS 2 bags as the distributions before Jazzy write them, with no message definitions: a bag
written by rosbags' Writer (metadata version 9, definitions stored) turned into the older
layouts (``metadata.yaml`` rewritten to versions 4 to 8 without ``type_description_hash``; the
sqlite3 database rewritten with the Foxy or Humble tables and no ``message_definitions``; the
mcap file written by rosbags' mcap writer with its schema records left out, channels of schema
id 0, or emptied) reads equal to the same data written with definitions, through the
distribution's standard definitions (``ros_distro``); a type that neither defines is one line
naming the topic and the type; a Humble-layout sqlite3 bag and a Humble-layout mcap bag of a
recording read equal to the EuRoC folder of it, and train, evaluate and predict."""

import contextlib
import os
import pathlib
import sqlite3
from unittest import mock

import numpy as np
import pytest
import recording_fixtures as rf
import yaml

from pidio_jax.data import recordings, rosbag, synthetic
from pidio_jax.data.types import DataFormatError

#: The metadata keys each version added after version 4 (rosbags' reader documents them).
_ADDED_IN = {5: ("files",), 6: ("custom_data",), 8: ("ros_distro",)}


def _old_metadata(bag: str, version: int) -> None:
    """``metadata.yaml`` of version ``version`` (4 ... 8): the keys added later removed, the QoS
    profiles as a YAML string (before version 9) and no ``type_description_hash``."""
    path = os.path.join(bag, "metadata.yaml")
    with open(path) as f:
        doc = yaml.safe_load(f)
    info = doc["rosbag2_bagfile_information"]
    info["version"] = version
    for since, keys in _ADDED_IN.items():
        if version < since:
            for k in keys:
                info.pop(k, None)
    for topic in info["topics_with_message_count"]:
        meta = topic["topic_metadata"]
        meta.pop("type_description_hash", None)
        meta["offered_qos_profiles"] = ""
    with open(path, "w") as f:
        yaml.safe_dump(doc, f)


def _old_sqlite(bag: str, tables: str) -> None:
    """The ``.db3`` rewritten with the tables of ``"foxy"`` (``topics`` with QoS profiles and
    ``messages``, no ``schema`` table) or ``"humble"`` (also ``schema`` version 3 and
    ``metadata``): no ``type_description_hash`` column, no ``message_definitions``."""
    (name,) = [f for f in os.listdir(bag) if f.endswith(".db3")]
    path = os.path.join(bag, name)
    src = sqlite3.connect(path)
    topics = src.execute("SELECT id, name, type, serialization_format FROM topics").fetchall()
    messages = src.execute("SELECT id, topic_id, timestamp, data FROM messages").fetchall()
    src.close()
    os.remove(path)
    db = sqlite3.connect(path)
    db.execute("CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT "
               "NULL, serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL)")
    db.execute("CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL, "
               "timestamp INTEGER NOT NULL, data BLOB NOT NULL)")
    if tables == "humble":
        db.execute("CREATE TABLE schema(schema_version INTEGER PRIMARY KEY, ros_distro TEXT NOT "
                   "NULL)")
        db.execute("INSERT INTO schema VALUES (3, 'humble')")
        db.execute("CREATE TABLE metadata(id INTEGER PRIMARY KEY, metadata_version INTEGER NOT "
                   "NULL, metadata TEXT NOT NULL)")
    db.executemany("INSERT INTO topics VALUES (?, ?, ?, ?, '')", topics)
    db.executemany("INSERT INTO messages VALUES (?, ?, ?, ?)", messages)
    db.commit()
    db.close()
    assert not _sqlite_tables(path) & {"message_definitions"}


def _sqlite_tables(path: str) -> set:
    db = sqlite3.connect(path)
    try:
        return {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    finally:
        db.close()


@contextlib.contextmanager
def _mcap_schemas(kind: str):
    """rosbags' mcap writer writing channels with no schema (``"none"``: schema id 0, no schema
    records) or with schemas of empty data (``"empty"``), as the early mcap plugin did."""
    from rosbags.rosbag2 import storage_mcap as m

    def schema_empty(bio, schema):
        m_write_schema(bio, schema._replace(data=""))

    def channel_schemaless(bio, channel, schemas):
        rec = m.BytesIO()
        m.write_uint16(rec, channel.id)
        m.write_uint16(rec, 0)
        m.write_string(rec, channel.topic)
        m.write_string(rec, channel.message_encoding)
        m.write_uint32(rec, len(channel.metadata))
        rec.write(channel.metadata)
        m.write_record(bio, 0x04, rec)

    m_write_schema = m.write_schema
    if kind == "empty":
        with mock.patch.object(m, "write_schema", schema_empty):
            yield
    else:
        assert kind == "none"
        with (mock.patch.object(m, "write_schema", lambda bio, schema: None),
              mock.patch.object(m, "write_channel", channel_schemaless)):
            yield


def _mcap_schema_records(bag: str) -> list[str]:
    """The data of every schema record of the bag's mcap file, as rosbags' mcap storage reads
    them (in the summary, or scanning the chunks where the summary has none)."""
    from rosbags.rosbag2.storage_mcap import McapReader

    (name,) = [f for f in os.listdir(bag) if f.endswith(".mcap")]
    reader = McapReader(pathlib.Path(bag, name))
    reader.open()
    try:
        return [s.data for s in reader.schemas.values()]
    finally:
        reader.close()


def write_old(fmt: str, base, seq, *, version: int = 5, tables: str = "humble",
              schemas: str = "none", **kw) -> str:
    """The sequence as a ROS 2 bag (``fmt`` "sqlite3" or "mcap") of the older layout."""
    if fmt == "mcap":
        with _mcap_schemas(schemas):
            path = rf.write_seq(fmt, base, seq, **kw)
    else:
        path = rf.write_seq(fmt, base, seq, **kw)
        _old_sqlite(path, tables)
    _old_metadata(path, version)
    return path


@pytest.fixture(scope="module")
def seq():
    return synthetic.simulate_sequence("handheld", 3.0, rate_hz=100, seed=5)


KEYS = ("imu_t_ns", "gyro", "acc", "truth_t_ns", "pos", "quat_xyzw")


def assert_same_streams(got, want):
    for key in KEYS:
        np.testing.assert_array_equal(getattr(got, key), getattr(want, key), err_msg=key)
    assert (got.imu_topic, got.truth_topic) == (want.imu_topic, want.truth_topic)
    assert got.topics == want.topics


# --------------------------------------------------------------------------------------------
# The rewritten bags are what the distributions write
# --------------------------------------------------------------------------------------------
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
    assert _sqlite_tables(humble) == {"schema", "metadata", "topics", "messages"}
    assert _mcap_schema_records(str(tmp_path / "mcap_5")) == []
    empty = write_old("mcap", tmp_path / "empty", seq, schemas="empty")
    assert _mcap_schema_records(empty) == ["", ""]
    assert all(_mcap_schema_records(rf.write_seq("mcap", tmp_path / "m", seq)))


# --------------------------------------------------------------------------------------------
# They read equal to the same data written with definitions
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("version, tables", [(4, "foxy"), (5, "humble"), (6, "humble"),
                                             (7, "humble"), (8, "humble")])
def test_sqlite3_without_definitions(tmp_path, seq, version, tables):
    want = rosbag.read_bag(rf.write_seq("sqlite3", tmp_path / "new", seq))
    old = write_old("sqlite3", tmp_path / "old", seq, version=version, tables=tables)
    assert_same_streams(rosbag.read_bag(old), want)


@pytest.mark.parametrize("version", [4, 5, 6, 7, 8])
@pytest.mark.parametrize("schemas", ["none", "empty"])
def test_mcap_without_definitions(tmp_path, seq, version, schemas):
    want = rosbag.read_bag(rf.write_seq("mcap", tmp_path / "new", seq))
    old = write_old("mcap", tmp_path / "old", seq, version=version, schemas=schemas)
    assert_same_streams(rosbag.read_bag(old), want)


@pytest.mark.parametrize("fmt", ["sqlite3", "mcap"])
@pytest.mark.parametrize("truth_type", list(rosbag.TRUTH_TYPES))
def test_each_truth_type_without_definitions(tmp_path, seq, fmt, truth_type):
    want = rosbag.read_bag(rf.write_seq(fmt, tmp_path / "new", seq, truth_type=truth_type))
    old = write_old(fmt, tmp_path / "old", seq, truth_type=truth_type)
    got = rosbag.read_bag(old)
    assert_same_streams(got, want)
    assert got.topics["/truth"].msgtype == truth_type
    np.testing.assert_array_equal(got.pos, seq.pos)


@pytest.mark.parametrize("distro", rosbag.ROS_DISTROS)
def test_every_distro_reads_a_humble_bag(tmp_path, seq, distro):
    """The types the readers take are the same in every distribution."""
    want = rosbag.read_bag(rf.write_seq("sqlite3", tmp_path / "new", seq))
    old = write_old("sqlite3", tmp_path / "old", seq)
    assert_same_streams(rosbag.read_bag(old, ros_distro=distro), want)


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


def test_a_bag_defining_some_types_takes_the_others_from_the_distro(tmp_path, seq):
    """An mcap bag whose IMU channel has a schema and whose truth channel has an empty one (as
    a plugin writes for a type it does not know)."""
    from rosbags.rosbag2 import storage_mcap as m

    write = m.write_schema

    def empty_for_pose(bio, schema):
        write(bio, schema._replace(data="") if "Pose" in schema.name else schema)

    want = rosbag.read_bag(rf.write_seq("mcap", tmp_path / "new", seq))
    with mock.patch.object(m, "write_schema", empty_for_pose):
        old = rf.write_seq("mcap", tmp_path / "old", seq)
    assert sorted(map(len, _mcap_schema_records(old)))[0] == 0
    assert_same_streams(rosbag.read_bag(old), want)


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
def _recording(tmp_path, seeds=(21, 21, 21)):
    """A handheld recording (EuRoC fixture clocks: truth 2 ms after the IMU) as an EuRoC folder,
    a Humble sqlite3 bag and a Humble mcap bag (``seeds``: of the sequence each one holds, in
    that order; distinct seeds make three recordings)."""
    import real_data_fixtures as rdf

    def args(seed):
        seq = synthetic.simulate_sequence("handheld", 25.0, rate_hz=100, seed=seed)
        t_ns = rf.stamps(seq)
        quat = rdf.matrix_to_quat_xyzw(seq.rot)
        return (t_ns, seq.gyro, seq.acc, t_ns[3:] + 2_000_000, seq.pos[3:], quat[3:])

    root = tmp_path / "recs"
    root.mkdir()
    paths = {"euroc": rf.write("euroc", root / "c_euroc", *args(seeds[0]))}
    for fmt, name, seed in (("sqlite3", "a_humble_db3", seeds[1]),
                            ("mcap", "b_humble_mcap", seeds[2])):
        with _mcap_schemas("none") if fmt == "mcap" else contextlib.nullcontext():
            paths[fmt] = rf.write(fmt, root / name, *args(seed))
        if fmt == "sqlite3":
            _old_sqlite(paths[fmt], "humble")
        _old_metadata(paths[fmt], 5)
    return str(root), paths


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


@pytest.mark.slow
def test_train_evaluate_predict_on_humble_bags(tmp_path, monkeypatch):
    """A folder of two Humble-layout bags and an EuRoC folder (three recordings) trains on
    the bags, evaluates on the EuRoC folder, and predicts a Humble bag."""
    import json
    import subprocess
    import sys

    root, paths = _recording(tmp_path, seeds=(21, 22, 23))
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = {**os.environ, "PIDIO_CACHE": str(tmp_path / "cache"), "JAX_PLATFORMS": "cpu"}
    work = str(tmp_path / "w")

    def run(*args):
        p = subprocess.run([sys.executable, "-m", *args], cwd=here, env=env, text=True,
                           capture_output=True, timeout=900)
        assert p.returncode == 0, p.stdout + p.stderr
        return p.stdout + p.stderr

    out = run("experiments.train", "--config=experiments/configs/recordings.py:accurate,quick",
              f"--config.data.root={root}", f"--workdir={work}", "--config.model.hidden=8",
              "--config.model.fc_features=(8,)", "--config.batch_size=8",
              "--config.max_train_windows=16", "--config.max_val_windows=8",
              "--config.num_epochs=1", "--config.data.ros_distro=humble", "--evaluate")
    assert "testing on the last (c_euroc)" in out
    results = json.load(open(os.path.join(work, "results.json")))
    assert list(results["sequences"]) == ["c_euroc"] and np.isfinite(results["average"]["ate"])
    assert json.load(open(os.path.join(work, "config.json")))["data"]["ros_distro"] == "humble"
    out = run("experiments.predict", f"--workdir={work}", f"--input={paths['mcap']}",
              f"--out={tmp_path / 'mcap.tum'}")
    assert "ATE (m)" in out and os.path.isfile(tmp_path / "mcap.tum")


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
