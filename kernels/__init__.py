"""Warp kernels of newton-servo, imported as `newton_servo.kernels` (pure Warp, no Python state).

Each module defines its kernels at import, named by a verb, inputs first and outputs last, with one
thin `launch_*` launcher each.
"""
