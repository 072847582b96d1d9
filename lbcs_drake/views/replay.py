"""The self-contained HTML replay of a run: ``replay.html``.

The replay (:func:`save_replay`) is made after the run from the logs, never inside the
simulation loop: the logged states are set, at a modest frame rate, in a second diagram (the
plant, a SceneGraph, the visualizer and the overlay of :mod:`lbcs_drake.systems.visualization`,
from :func:`lbcs_drake.systems.builders.build_scene_diagram`), published into a Meshcat
recording, and written with ``Meshcat.StaticHtml()``: one file that opens with no network.
The platform-centre and end-effector paths are drawn as lines.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np
from pydrake.geometry import Meshcat, Rgba

from lbcs_drake.systems.builders import build_scene_diagram
from lbcs_drake.systems.visualization import OVERLAY_PREFIX, VISUALIZER_PREFIX, start_meshcat

#: The replay's frame rate [frames per simulated second]: modest, to keep the file small.
REPLAY_FRAME_RATE = 5.0

#: At most this many frames in a replay: long runs are recorded at a lower frame rate.
REPLAY_MAX_FRAMES = 240

PLATFORM_PATH_RGBA = Rgba(0.93, 0.45, 0.08, 1.0)
END_EFFECTOR_PATH_RGBA = Rgba(0.10, 0.35, 0.85, 1.0)


def _frames(result, frame_rate: float):
    """(times, states, phases) of the replay: the logs interpolated at frame_rate."""
    t = np.asarray(result.time)
    if len(t) == 0:
        return t, np.zeros((0, result.state.shape[1])), np.zeros(0)
    count = max(1, math.floor((t[-1] - t[0]) * frame_rate + 1e-9) + 1)
    times = t[0] + np.arange(count) / frame_rate
    if times[-1] < t[-1]:
        times = np.append(times, t[-1])
    states = np.stack([np.interp(times, t, column) for column in result.state.T], axis=1)
    # the phase holds from one sample to the next
    phases = result.phase[np.clip(np.searchsorted(t, times, side="right") - 1, 0, len(t) - 1)]
    return times, states, phases


def record_replay(result, meshcat: Meshcat, frame_rate: float = REPLAY_FRAME_RATE) -> None:
    """Records the logged run into meshcat's animation and publishes it.

    Args:
        result: a ``simulate.SimulationResult``.
        meshcat: where to record (its current scene is replaced).
        frame_rate: frames per simulated second.
    """
    duration = float(result.time[-1] - result.time[0]) if len(result.time) else 0.0
    if duration * frame_rate > REPLAY_MAX_FRAMES:
        frame_rate = REPLAY_MAX_FRAMES / duration  # long runs: fewer frames per second
    meshcat.Delete(VISUALIZER_PREFIX)
    meshcat.Delete(OVERLAY_PREFIX)
    diagram, handles = build_scene_diagram(
        result.scenario, meshcat=meshcat, publish_period=1.0 / frame_rate
    )
    overlay = handles.overlay
    context = diagram.CreateDefaultContext()
    plant_context = handles.plant.GetMyContextFromRoot(context)
    phase_port = overlay.GetInputPort("phase")
    overlay_context = overlay.GetMyContextFromRoot(context)
    times, states, phases = _frames(result, frame_rate)
    _draw_paths(meshcat, result)
    meshcat.StartRecording(frame_rate, set_visualizations_while_recording=False)
    for t, x, phase in zip(times, states, phases):
        context.SetTime(float(t))
        handles.plant.set_state(plant_context, x)
        phase_port.FixValue(overlay_context, [float(phase)])
        diagram.ForcedPublish(context)
    meshcat.StopRecording()
    animation = meshcat.get_mutable_recording()
    animation.set_autoplay(True)
    meshcat.PublishRecording()


def _draw_paths(meshcat: Meshcat, result) -> None:
    """The platform centre's path (on the ground) and the end-effector's path, as lines."""
    if len(result.time) == 0:
        return
    centre = np.column_stack([result.state[:, 0], result.state[:, 1],
                              np.full(len(result.state), 0.02)])
    meshcat.SetLine(f"{OVERLAY_PREFIX}/paths/platform_centre", centre.T.copy(), 3.0,
                    PLATFORM_PATH_RGBA)
    meshcat.SetLine(f"{OVERLAY_PREFIX}/paths/end_effector", result.end_effector.T.copy(), 3.0,
                    END_EFFECTOR_PATH_RGBA)


def save_replay(result, path, frame_rate: float = REPLAY_FRAME_RATE) -> Path:
    """Writes ``replay.html``: the run as a self-contained Meshcat recording.

    Args:
        result: a ``simulate.SimulationResult``.
        path: the HTML file to write.
        frame_rate: frames per simulated second.

    Returns:
        The path written.
    """
    drake_log = logging.getLogger("drake")
    level = drake_log.level
    drake_log.setLevel(logging.WARNING)  # a private server for the recording: no URL to show
    try:
        meshcat = start_meshcat()
    finally:
        drake_log.setLevel(level)
    record_replay(result, meshcat, frame_rate)
    path = Path(path)
    path.write_text(meshcat.StaticHtml())
    return path
