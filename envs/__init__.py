"""MuJoCo reaching environments with joint-acceleration actions (see README)."""
