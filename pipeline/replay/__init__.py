"""Replay: MuJoCo's scene along a trajectory, Rerun recordings, and the replay stage."""
