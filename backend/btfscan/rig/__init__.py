"""The rig: kinematics of the 4-axis stage, stage drivers and simulators, cameras (issue 3)."""
