"""A thin PyBullet wrapper: one :class:`~pybullet_utils.bullet_client.BulletClient` per environment.

Never touches the global ``pybullet`` connection, so many environments can live in one process
(and in Gymnasium vector environments). DIRECT (headless) by default; ``gui=True`` opens the
PyBullet GUI. :meth:`Simulation.render_rgb` draws with the TinyRenderer, which works headless.

PyBullet's C library prints a build-time banner when imported and ``argv[0]=`` when it connects
(straight to file descriptors 1 and 2, past ``sys.stdout``). Both are silenced here
(:func:`quiet_c_output`): importing this module imports ``pybullet`` quietly, and a DIRECT
connection is made quietly. The GUI keeps its messages (they can matter to a person at the
window). ``sfm_envs/__init__.py`` imports this module first, so the banner never shows.

Units: SI (m, s, kg, N, N·m). The world frame has z up and gravity ``(0, 0, -g)``.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
import tempfile
from collections.abc import Iterator

import numpy as np

__all__ = ["Simulation", "quiet_c_output"]

_LIBC = ctypes.CDLL(None)


@contextlib.contextmanager
def quiet_c_output() -> Iterator[None]:
    """Send whatever C code writes to file descriptors 1 and 2 to ``os.devnull`` meanwhile.

    Python's own buffered output is flushed first, and C's ``stdout`` buffer is flushed before
    the descriptors are restored (on a pipe it is fully buffered, so without that the text
    would come out later, after the restore).
    """
    for stream in (sys.stdout, sys.stderr):
        if stream is not None:
            with contextlib.suppress(Exception):
                stream.flush()
    saved: list[tuple[int, int]] = []
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        for fd in (1, 2):
            try:
                copy = os.dup(fd)
            except OSError:  # closed (a daemon): nothing to silence there
                continue
            saved.append((fd, copy))
            os.dup2(devnull, fd)
        yield
    finally:
        _LIBC.fflush(None)
        for fd, copy in saved:
            os.dup2(copy, fd)
            os.close(copy)
        os.close(devnull)


with quiet_c_output():
    import pybullet  # noqa: E402 - its build-time banner goes to /dev/null
from pybullet_utils.bullet_client import BulletClient  # noqa: E402

#: window size of the GUI (``connect`` options): small enough to leave room for the terminal
#: with the key map beside it (the frame rate measured the same at PyBullet's 1024 x 768)
GUI_OPTIONS = "--width=800 --height=600"
#: ``configureDebugVisualizer`` flags set on a GUI connection: no side panels, no shadow pass,
#: no RGB/depth/segmentation previews. With software OpenGL (Mesa llvmpipe, e.g. under Xvfb)
#: frames are drawn faster and so are the physics calls, which wait for the renderer
#: (benchmarks/results/gui_frame_rate.json, 3 runs under Xvfb: 48.4-66.8 -> 230.3-241.4 frames/s,
#: medians per environment; as history, commit ef00860 of 2026-12-16 measured 11-18 -> 93-165)
GUI_VISUALIZER_FLAGS: dict[int, int] = {
    pybullet.COV_ENABLE_GUI: 0,
    pybullet.COV_ENABLE_SHADOWS: 0,
    pybullet.COV_ENABLE_RGB_BUFFER_PREVIEW: 0,
    pybullet.COV_ENABLE_DEPTH_BUFFER_PREVIEW: 0,
    pybullet.COV_ENABLE_SEGMENTATION_MARK_PREVIEW: 0,
}


class Simulation:
    """One physics world.

    Parameters
    ----------
    control_dt:
        Seconds per :meth:`step` (one environment step).
    substeps:
        Physics substeps per :meth:`step`; the physics time step is ``control_dt / substeps``.
        Bullet runs them inside one ``stepSimulation`` call (``numSubSteps``).
    gravity:
        Magnitude of gravity, m/s^2, along world -z.
    gui:
        Open the PyBullet GUI instead of a DIRECT (headless) connection.
    """

    def __init__(
        self,
        control_dt: float = 0.01,
        substeps: int = 10,
        gravity: float = 9.81,
        gui: bool = False,
    ) -> None:
        if not (np.isfinite(control_dt) and control_dt > 0):
            raise ValueError(f"control_dt={control_dt!r} s must be positive and finite.")
        if int(substeps) < 1:
            raise ValueError(f"substeps={substeps!r} must be an integer >= 1.")
        self.control_dt = float(control_dt)
        self.substeps = int(substeps)
        self.physics_dt = self.control_dt / self.substeps
        self.gravity = float(gravity)
        self.gui = bool(gui)
        if gui:
            self.client: BulletClient | None = BulletClient(
                connection_mode=pybullet.GUI, options=GUI_OPTIONS)
        else:
            with quiet_c_output():
                self.client = BulletClient(connection_mode=pybullet.DIRECT)
        self._configure()
        self._step_fn = self.client.stepSimulation
        if gui:
            for flag, value in GUI_VISUALIZER_FLAGS.items():
                self.client.configureDebugVisualizer(flag, value)

    def _configure(self) -> None:
        """Empty the world and apply this object's gravity and engine settings."""
        c = self._require()
        c.resetSimulation()
        c.setGravity(0.0, 0.0, -self.gravity)
        c.setPhysicsEngineParameter(
            fixedTimeStep=self.physics_dt,
            numSubSteps=0,
            numSolverIterations=50,
            # Bullet's default early exit (residual 1e-7) leaves the velocity motors creeping
            # (~6e-4 rad/s) and the correction impulses show in the joint reaction (0.5 % of
            # the payload weight at 1 kHz); 1e-9 brings the static reading to ~1e-5 relative.
            solverResidualThreshold=1e-9,
            deterministicOverlappingPairs=1,
            jointFeedbackMode=pybullet.JOINT_FEEDBACK_IN_JOINT_FRAME,
        )

    def reset_world(self) -> None:
        """Remove every body and saved state (``resetSimulation``); keep the settings above.

        For environments whose world changes between episodes (a new arena): the rebuilt world
        is then the same as in a freshly created :class:`Simulation`.
        """
        self._configure()

    # -- world building --------------------------------------------------------------------
    def load_urdf_text(self, text: str, **kwargs: object) -> int:
        """Load a URDF given as a string (written to a temporary file, then removed).

        Keyword arguments go to ``loadURDF``. Returns the body id.
        """
        c = self._require()
        fd, path = tempfile.mkstemp(suffix=".urdf", prefix="sfm_envs_")
        try:
            with os.fdopen(fd, "w") as f:
                f.write(text)
            return int(c.loadURDF(path, **kwargs))
        finally:
            os.unlink(path)

    def add_box(
        self,
        half_extents: tuple[float, float, float],
        position: tuple[float, float, float],
        orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0),
        rgba: tuple[float, float, float, float] = (0.55, 0.45, 0.35, 1.0),
        contact_stiffness: float | None = None,
        contact_damping: float | None = None,
        lateral_friction: float = 0.6,
    ) -> int:
        """A static (mass 0) box in the world frame; optional compliant contact (N/m, N s/m)."""
        c = self._require()
        col = c.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half_extents)
        vis = c.createVisualShape(pybullet.GEOM_BOX, halfExtents=half_extents, rgbaColor=rgba)
        body = int(c.createMultiBody(0.0, col, vis, basePosition=position,
                                     baseOrientation=orientation))
        kw: dict[str, float] = {"lateralFriction": lateral_friction}
        if contact_stiffness is not None and contact_damping is not None:
            kw.update(contactStiffness=contact_stiffness, contactDamping=contact_damping)
        c.changeDynamics(body, -1, **kw)
        return body

    # -- time ------------------------------------------------------------------------------
    def step(self) -> None:
        """Advance ``control_dt`` seconds (``substeps`` physics steps)."""
        if self.client is None:
            raise RuntimeError("the simulation is closed; create a new environment.")
        step = self._step_fn
        for _ in range(self.substeps):
            step()

    def save_state(self) -> int:
        """Snapshot the whole world in memory; returns a state id for :meth:`restore_state`."""
        return int(self._require().saveState())

    def restore_state(self, state_id: int) -> None:
        """Restore a snapshot from :meth:`save_state` (no URDF is reloaded)."""
        self._require().restoreState(stateId=state_id)

    # -- rendering -------------------------------------------------------------------------
    def render_rgb(
        self,
        width: int = 320,
        height: int = 240,
        target: tuple[float, float, float] = (0.5, -0.1, 0.6),
        distance: float = 1.5,
        yaw: float = 50.0,
        pitch: float = -25.0,
        fov: float = 60.0,
    ) -> np.ndarray:
        """A ``uint8 (height, width, 3)`` RGB image from the TinyRenderer (works headless)."""
        c = self._require()
        view = c.computeViewMatrixFromYawPitchRoll(
            cameraTargetPosition=target, distance=distance, yaw=yaw, pitch=pitch, roll=0.0,
            upAxisIndex=2,
        )
        proj = c.computeProjectionMatrixFOV(fov=fov, aspect=width / height, nearVal=0.05,
                                            farVal=10.0)
        _, _, rgba, _, _ = c.getCameraImage(
            width, height, viewMatrix=view, projectionMatrix=proj,
            renderer=pybullet.ER_TINY_RENDERER,
        )
        img = np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)
        return np.ascontiguousarray(img[:, :, :3])

    # -- lifetime --------------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        """Whether the physics server is still connected."""
        return self.client is not None

    def _require(self) -> BulletClient:
        if self.client is None:
            raise RuntimeError("the simulation is closed; create a new environment.")
        return self.client

    def close(self) -> None:
        """Disconnect; safe to call more than once."""
        if self.client is not None:
            try:
                self.client.disconnect()
            except pybullet.error:
                pass
            self.client = None

    def __del__(self) -> None:  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:
            pass
