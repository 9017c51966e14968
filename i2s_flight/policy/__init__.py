"""Policies that act directly from images (no subgoal, no servo law): the paper's
Pose-Diffusion baseline (:mod:`.pose_diffusion`, trained by :mod:`.train`).

Nothing is imported here, so ``import i2s_flight.policy`` needs no torch; import
``i2s_flight.policy.pose_diffusion`` where the policy is used.
"""
