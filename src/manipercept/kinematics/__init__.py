"""Kinematics from tracked parts: permissible motion models (seed 000)."""

from manipercept.kinematics.motion_model import (
    MotionModel,
    MotionModelConfig,
    assign_constraints,
    average_axis,
    estimate_motion_models,
    lambda_from_direction,
    pair_bearings_with_rods,
    permissible_direction,
    push_plan,
)

__all__ = [
    "MotionModel",
    "MotionModelConfig",
    "assign_constraints",
    "average_axis",
    "estimate_motion_models",
    "lambda_from_direction",
    "pair_bearings_with_rods",
    "permissible_direction",
    "push_plan",
]
