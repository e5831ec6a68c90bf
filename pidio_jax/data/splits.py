"""The datasets' published splits, defined once (the readers, the synthetic domains that mirror
them and the data configs all import them from here)."""

#: KITTI odometry sequences 00-10 (03 has no 100 Hz raw extract, see ``KITTI_NO_EXTRACT``).
KITTI_ODOMETRY_IDS = ("00", "01", "02", "03", "04", "05", "06", "07", "08", "09", "10")
#: The paper's KITTI test sequences (Table I).
KITTI_TEST = ("05", "07", "10")
#: The paper's OxIOD handheld test sequences (Table II), as (folder, sequence number).
OXIOD_HANDHELD_TEST = (("data1", 2), ("data1", 5), ("data1", 6), ("data3", 1), ("data4", 1),
                       ("data4", 3), ("data5", 1))
