"""The data contract every part of the project shares.

One place for joint names and order, rates, window lengths, units and frames. Loaders convert
into this contract once; the model, the exported graph's card and the server all read it from here
(the server reads it from the card, which export writes from here).
"""

from __future__ import annotations

# --- rates and windows -------------------------------------------------------------------------
CAPTURE_RATE_HZ = 120  # motion capture rate of CoMaD
RATE_HZ = 15  # the model's rate: every 8th capture frame
CAPTURE_STRIDE = CAPTURE_RATE_HZ // RATE_HZ  # 8
HISTORY_FRAMES = 15  # 1 s observed, oldest first; the last frame is "now"
HORIZON_FRAMES = 15  # 1 s forecast, the first frame is now + 1/15 s
WINDOW_FRAMES = HISTORY_FRAMES + HORIZON_FRAMES

# --- units and frames --------------------------------------------------------------------------
UNITS = "m"
WORLD_FRAME = "z-up, right-handed, metres (ROS REP-103)"
QUATERNION_ORDER = "xyzw"

# --- the human: 9 upper-body joints, in this order ---------------------------------------------
HUMAN_JOINTS = (
    "BackTop",
    "LShoulderBack",
    "RShoulderBack",
    "LElbowOut",
    "RElbowOut",
    "LWristOut",
    "RWristOut",
    "LHandOut",
    "RHandOut",
)
N_JOINTS = len(HUMAN_JOINTS)  # 9
HUMAN_DIM = N_JOINTS * 3  # 27
WRIST_HAND_JOINTS = (5, 6, 7, 8)  # LWristOut, RWristOut, LHandOut, RHandOut ("wrist FDE")

# --- the other agent: 2 keypoints ---------------------------------------------------------------
# A human partner is represented by its two hands; a robot by two points on its end effector's
# approach (z) axis. The first robot keypoint corresponds to the human's RWristOut, the second to
# RHandOut.
PARTNER_JOINTS = ("LHandOut", "RHandOut")
PARTNER_JOINT_INDICES = (7, 8)  # into HUMAN_JOINTS
ROBOT_KEYPOINTS = ("finger_base", "grasp_point")
ROBOT_KEYPOINT_OFFSETS_M = (0.0584, 0.1984)  # along the flange's z axis, past the flange
N_KEYPOINTS = 2
OTHER_DIM = N_KEYPOINTS * 3  # 6

# --- the exported graph's tensors ----------------------------------------------------------------
INPUT_HUMAN_HISTORY = "human_history"  # float32 [B, 15, 9, 3], world frame
INPUT_ROBOT_HISTORY = "robot_history"  # float32 [B, 15, 2, 3], world frame
INPUT_CANDIDATES = "candidates"  # float32 [B, K, 2, 3], keypoints at t + 1 s, world frame
OUTPUT_HUMAN_FUTURE = "human_future"  # float32 [B, K, 15, 9, 3], world frame
