"""Drawing the Gymnasium env's frames with ``jaxcross.view.render`` (imported on first use)."""

from __future__ import annotations

import numpy as np

RENDER_FPS = 60
CAR_COLOUR = "blue"
START_VELOCITY = (0.0, -2.0)  # the pedestrian faces up before its first move


def ped_velocity(previous, features, velocity) -> np.ndarray:
    """The pedestrian's last move (its facing and walking animation): the change of its
    position where it is present in both raw observations, else ``velocity``. Any leading axes."""
    both = (previous[..., 10] > 0) & (features[..., 10] > 0)
    return np.where(both[..., None], features[..., 8:10] - previous[..., 8:10], velocity)


def scene(features, direction, ped_velocity, frame):
    """The ``jaxcross.view.render.Scene`` of one raw observation."""
    from jaxcross.view.render import Scene

    ped = tuple(float(v) for v in features[8:12]) if features[10] > 0 else None
    return Scene(car_rect=tuple(float(v) for v in features[0:4]), direction=int(direction),
                 colour=CAR_COLOUR, ped_rect=ped,
                 ped_velocity=tuple(float(v) for v in ped_velocity), frame=int(frame))


def new_renderer():
    from jaxcross.view.render import Renderer

    return Renderer()
