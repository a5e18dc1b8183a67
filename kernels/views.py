"""Which environments a whole-frame renderer (Newton's SensorCamera) draws, and their region of interest."""

from __future__ import annotations

import warp as wp


@wp.kernel
def select_views(env_mask: wp.array[wp.int32], view_level: wp.array[wp.int32], level: int, skip: wp.int32,
                 world_indices: wp.array[wp.int32]):
    """View i renders world i where the mask is set (an empty mask: every view) and, given view levels, its level is
    `level`; it keeps its old image elsewhere (`skip`)."""
    i = wp.tid()
    on = True
    if env_mask.shape[0] > 0:
        on = env_mask[i] != 0
    if view_level.shape[0] > 0:
        on = on and view_level[i] == level
    if on:
        world_indices[i] = i
    else:
        world_indices[i] = skip


@wp.kernel
def fill_full_roi(width: int, height: int, env_mask: wp.array[wp.int32], roi: wp.array[wp.vec4i]):
    """The whole frame as the region of interest of every environment in the mask (all when it is empty)."""
    i = wp.tid()
    if env_mask.shape[0] > 0:
        if env_mask[i] == 0:
            return
    roi[i] = wp.vec4i(0, 0, width - 1, height - 1)


def launch_select_views(env_mask, view_level, level: int, skip: int, world_indices) -> None:
    """Launcher of `select_views` (`view_level` empty: no level)."""
    wp.launch(select_views, dim=world_indices.shape[0], inputs=[env_mask, view_level, int(level), skip],
              outputs=[world_indices], device=world_indices.device)


def launch_fill_full_roi(width: int, height: int, env_mask, roi) -> None:
    """Launcher of `fill_full_roi`."""
    wp.launch(fill_full_roi, dim=roi.shape[0], inputs=[width, height, env_mask], outputs=[roi], device=roi.device)
