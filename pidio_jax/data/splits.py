"""The datasets' published splits, defined once (the readers, the synthetic domains that mirror
them and the data configs all import them from here)."""

#: KITTI odometry sequences 00-10 (03 has no 100 Hz raw extract, see ``KITTI_NO_EXTRACT``).
KITTI_ODOMETRY_IDS = ("00", "01", "02", "03", "04", "05", "06", "07", "08", "09", "10")
#: The paper's KITTI test sequences (Table I).
KITTI_TEST = ("05", "07", "10")
#: The paper's OxIOD handheld test sequences (Table II), as (folder, sequence number).
OXIOD_HANDHELD_TEST = (("data1", 2), ("data1", 5), ("data1", 6), ("data3", 1), ("data4", 1),
                       ("data4", 3), ("data5", 1))
#: The 11 EuRoC MAV sequences (ASL format; folders may carry the difficulty, ``MH_01_easy``).
EUROC_SEQUENCES = ("MH_01", "MH_02", "MH_03", "MH_04", "MH_05", "V1_01", "V1_02", "V1_03",
                   "V2_01", "V2_02", "V2_03")
#: EuRoC test split (not from the paper, which has no EuRoC experiment): the hardest sequence
#: of each environment and the second difficult machine-hall one, as is common in learned
#: inertial odometry on EuRoC; the other 7 train (validation: the tail of each).
EUROC_TEST = ("MH_04", "MH_05", "V1_03", "V2_03")
#: Test flights of the synthetic aggressive domain (no published dataset: four of its 14
#: flights, ``flight_<id>``).
AGGRESSIVE_TEST = ("03", "07", "10", "13")
