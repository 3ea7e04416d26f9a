# Static part of croissant.json (Croissant 1.1 JSON-LD, with its Responsible-AI
# vocabulary). tomd convert writes these keys as they are, then the generated ones:
# name and keywords (card_metadata.yaml's pretty_name and tags), version (the
# repository's TOMD format version), licence, citation (citation.bib), distribution
# (every Parquet file with its sha256, one file set per config), record sets (fields
# from the format's schema, splits from tomd_info.json), and a sentence about this
# copy added to rai:dataCollectionRawData, rai:dataPreprocessingProtocol and
# rai:dataBiases. Every statement below is the TOMD paper's (Sun, Li, E,
# Atapour-Abarghouei, Breckon, 2025) unless it says it is about this conversion.
description: >-
  TOMD, the Trail-based Off-road Multimodal Dataset, for traversable pathway
  segmentation on narrow woodland trails under challenging illumination. A Rover Pro
  4WD robot drove the same trail route in low, medium and bright ambient light,
  recording an Ouster OS1-128 LiDAR, a ZED X stereo camera and its IMU, a u-blox
  ZED-F9P RTK GNSS receiver, a Yoctopuce Light V4 lux meter and the teleoperation
  commands. Every stream is aligned to the LiDAR's 10 Hz clock; annotated frames carry
  a binary traversable / non-traversable mask of the left image. This repository is a
  conversion by tomd-datasets (tomd convert): Parquet files of synchronised frames with
  the left (and right) image, the LiDAR projected into the left image (D_s), its
  IP_Basic completion (D_d), the mask, lux and its illumination level, GNSS, IMU and
  teleoperation command, in three configs (annotated, annotated_by_sequence, sequences).
url: https://github.com/yyyxs1125/TMOD
datePublished: "2025"
creator:
  - {"@type": "sc:Person", name: Yixin Sun, affiliation: "Department of Computer Science, Durham University, UK"}
  - {"@type": "sc:Person", name: Li Li, affiliation: "Department of Engineering, King's College London, UK"}
  - {"@type": "sc:Person", name: Wenke E, affiliation: "Department of Computer Science, Durham University, UK"}
  - {"@type": "sc:Person", name: Amir Atapour-Abarghouei, affiliation: "Department of Computer Science, Durham University, UK"}
  - {"@type": "sc:Person", name: Toby P. Breckon, affiliation: "Department of Computer Science, Durham University, UK"}
rai:dataCollection: >-
  Nine traversals of one route on hilly woodland trails near the Department of
  Mathematics and Computer Science, Durham University, UK (grassland, bushes, trees,
  leaf-covered ground, slopes), five from the start to the end point and four in
  reverse, about five minutes each at about 0.2 m/s, teleoperated, repeated at
  different times of day in July and August to cover varying ambient light. The
  sensors (Ouster OS1-128 LiDAR, 128 x 2048 points at 10 Hz; ZED X stereo camera and
  its 400 Hz IMU; u-blox ZED-F9P RTK GNSS, up to 20 Hz; Yoctopuce Light V4 lux meter,
  0.01 lx resolution up to 83 klx, 10 Hz; teleoperation commands) publish ROS1
  (Noetic) topics to an NVIDIA Jetson Orin NX, recorded as one ROS bag per sequence.
  LiDAR-to-camera calibration is target-based, then refined target-less; the other
  sensors keep their factory calibration. Synchronisation is in software: every stream
  is down-sampled to the LiDAR's 10 Hz clock by ROS timestamps.
rai:dataCollectionType:
  - Physical data collection
  - Direct measurement
  - Field Studies
rai:dataCollectionMissingData: >-
  A frame is one LiDAR sweep. A sweep without a left image within tolerance is dropped;
  a stream without a sample within tolerance (right image, lux, GNSS, IMU, teleoperation
  command) leaves its column null. tomd_info.json counts every sweep read, kept and
  dropped by reason, per sequence.
rai:dataCollectionRawData: >-
  ROS1 bags, one per sequence. The public release ships them extracted: rectified
  left and right PNG images, point clouds as .npy (x, y, z, intensity), CSV files of
  IMU, GNSS, lux and teleoperation commands, and the calibration.
rai:dataPreprocessingProtocol:
  - >-
    Frames are assembled on the LiDAR clock: each sweep is matched to the nearest left
    and right images, lux (interpolated), GNSS fix and teleoperation command within
    tolerances, and to the IMU interpolated at the sweep time; all times are integer
    nanoseconds since the Unix epoch.
  - >-
    D_s: the LiDAR points projected into the left image with the paper's equation,
    p' = R p + t, (u, v) = round(K p' / z') - (1, 1), keeping the nearest point per
    pixel; D_d: D_s completed by IP_Basic (Ku et al., 2018). Both are stored as uint16
    PNG of metres x 256 (0 = no depth).
  - >-
    Illumination level from lux at the frame time: low below 100 lx, medium 100 to
    10 000 lx, high above 10 000 lx (the paper's bins).
  - >-
    Images recorded encoded (PNG, JPEG) are stored as their own bytes after a decode
    check; raw images as lossless PNG; masks as 8-bit PNG with 1 = traversable.
rai:dataAnnotationProtocol:
  - >-
    Left-camera images of synchronised frames are labelled per pixel as traversable or
    non-traversable (a two-state binary label): Fast SLIC superpixels give the first
    segmentation, which a human annotator refines.
  - >-
    The paper annotates one sequence fully and every tenth frame of three more:
    3,508 frames, split at random 8:1:1 into training, validation and test, and the
    test frames by illumination level.
rai:machineAnnotationTools:
  - Fast SLIC superpixels (guidance for the human annotator, who refines every mask)
rai:annotationsPerItem: One binary mask per annotated frame.
rai:dataUseCases:
  - >-
    Training and evaluating traversable pathway segmentation on narrow off-road trails
    from camera and LiDAR, per illumination level (the paper's benchmark: pixel
    accuracy, IoU and F1 of the traversable class on test_low, test_medium, test_high
    and test).
  - >-
    Studying camera-LiDAR fusion (early, cross and mixed) under low, medium and bright
    ambient light.
  - >-
    Research on trail-based robot navigation and exploration, for example wide-area
    search and rescue and incident management such as forest fires (the paper's
    motivating applications), with RTK GNSS, IMU and teleoperation commands.
rai:dataLimitations:
  - >-
    One route at one site, in one season (July and August), nine traversals: terrain,
    vegetation, seasons and weather beyond it are not covered, and a model trained on
    TOMD alone may not transfer to them.
  - >-
    At 10 Hz and 0.2 m/s neighbouring frames are nearly identical, so the paper's random
    frame split (config annotated) puts near-duplicates on both sides of the train/test
    boundary and flatters every score; annotated_by_sequence assigns whole sequences.
  - >-
    Labels are binary (traversable or not): no obstacle types, surface roughness or
    other terrain classes.
  - >-
    Lux is measured at the robot, once per frame; the illumination level is a bin of
    that reading, not a measure of each image's exposure (canopy shade varies within
    a frame).
  - >-
    Not a safety certification: segmentation scores on TOMD do not establish that a
    robot will navigate safely.
rai:dataBiases:
  - >-
    The frames come from one route, driven in both directions at different times of
    day: scenes repeat, and the illumination levels are not balanced.
rai:personalSensitiveInformation:
  - >-
    The paper reports no personal data and no anonymisation step. The recordings are of
    trails on university grounds; GNSS positions locate the robot's route.
rai:dataSocialImpact: >-
  Aims at more reliable trail-following robots in poor light, for applications such as
  wide-area search and rescue and incident management (the paper's motivation).
rai:dataReleaseMaintenancePlan: >-
  The authors publish TOMD at https://github.com/yyyxs1125/TMOD and plan more routes,
  seasonal and weather variation and finer annotations (the paper's future work). A
  converted copy is checked against its tomd_info.json by tomd validate.
