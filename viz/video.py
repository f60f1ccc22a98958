"""A short MP4 of a run from MuJoCo's offscreen renderer, tracking the vehicle.

Run as ``python -m quadmj.viz.video RUN_DIR OUT.mp4`` with ``MUJOCO_GL=egl`` (or ``osmesa``) set before
MuJoCo is imported — :func:`quadmj.viz.figures.render_video` does that in a child process. The logged
``qpos`` and rotor states are written into an :class:`mujoco.MjData`, :func:`mujoco.mj_forward`
places the bodies, and frames are rendered at ``fps`` with a tracking camera; the reference path
(orange) and the flown trail so far (blue) are drawn into the scene as line segments. A flight
longer than ``max_seconds`` is shown time-lapsed. Frames are piped to ``ffmpeg`` (H.264) when it is
on the PATH, else written with imageio when that can encode MP4.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

from quadmj.errors import ConfigError, QuadmjError

__all__ = ["write_video"]

_REF_RGBA = np.array([1.0, 0.55, 0.0, 1.0], dtype=np.float32)
_TRAIL_RGBA = np.array([0.12, 0.35, 0.86, 1.0], dtype=np.float32)
_MAX_SEGMENTS = 300  # per path, so the scene's geom buffer cannot overflow
_MAX_ROWS = 100_000  # steps read of a longer log (strided while read: a video shows at most fps x max_seconds)


class _Encoder:
    """Raw RGB frames in, an MP4 out: ffmpeg through a pipe, else imageio."""

    def __init__(self, out: Path, width: int, height: int, fps: int) -> None:
        self.out = out
        ffmpeg = shutil.which("ffmpeg")
        self._proc = None
        self._writer = None
        if ffmpeg:
            cmd = [ffmpeg, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{width}x{height}",
                   "-r", str(fps), "-i", "-", "-an", "-c:v", "libx264", "-pix_fmt", "yuv420p", "-crf", "26",
                   "-movflags", "+faststart", str(out)]  # fmt: skip
            self._proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
            return
        try:
            import imageio.v2 as imageio

            self._writer = imageio.get_writer(str(out), fps=fps, codec="libx264", quality=6)
        except Exception as exc:  # imageio without its ffmpeg plugin raises several kinds
            raise ConfigError(f"no video encoder: install ffmpeg (Debian package ffmpeg) ({exc})") from None

    def write(self, rgb: np.ndarray) -> None:
        if self._proc is not None:
            assert self._proc.stdin is not None
            self._proc.stdin.write(np.ascontiguousarray(rgb, dtype=np.uint8).tobytes())
        else:
            self._writer.append_data(rgb)

    def close(self) -> None:
        if self._proc is not None:
            assert self._proc.stdin is not None
            self._proc.stdin.close()
            err = self._proc.stderr.read().decode(errors="replace") if self._proc.stderr else ""
            if self._proc.wait() != 0:
                raise ConfigError(f"ffmpeg failed to encode {self.out}: {err.strip()[-300:]}")
        else:
            self._writer.close()


def _decimate(pts: np.ndarray, n: int = _MAX_SEGMENTS + 1) -> tuple[np.ndarray, np.ndarray]:
    """At most ``n`` of the points (M, 3), and their indices into ``pts``."""
    idx = np.unique(np.r_[np.linspace(0, len(pts) - 1, min(len(pts), n)).round().astype(int), len(pts) - 1])
    return pts[idx], idx


def _add_path(scene, p: np.ndarray, rgba: np.ndarray, width: float) -> None:
    """Append line segments joining the points ``p`` (M, 3) [m, world] to an :class:`mujoco.MjvScene`."""
    import mujoco

    zero, eye = np.zeros(3), np.eye(3).ravel()
    for a, b in zip(p[:-1], p[1:], strict=True):
        if scene.ngeom >= scene.maxgeom:
            return
        g = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_LINE, zero, zero, eye, rgba)
        mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_LINE, width, a, b)
        scene.ngeom += 1


def write_video(
    run_dir: str | os.PathLike,
    out: str | os.PathLike,
    fps: int = 25,
    width: int = 640,
    height: int = 360,
    max_seconds: float = 12.0,
) -> Path:
    """Render a run to an MP4 file.

    Parameters
    ----------
    run_dir : str or os.PathLike
        The run directory.
    out : str or os.PathLike
        MP4 to write.
    fps : int
        Frame rate of the video [Hz].
    width, height : int
        Frame size [px] (clamped to the model's offscreen buffer).
    max_seconds : float
        Longest video [s]; a longer flight is time-lapsed to fit.

    Returns
    -------
    pathlib.Path
        ``out``.
    """
    import mujoco

    from quadmj.plant import Plant
    from quadmj.runlog import load_run

    run = load_run(run_dir, max_rows=_MAX_ROWS)
    out = Path(out)
    plant = Plant.from_path(run.model_path)
    model = plant.model
    width = min(width, int(model.vis.global_.offwidth))
    height = min(height, int(model.vis.global_.offheight))
    width -= width % 2  # H.264 with yuv420p needs even sizes
    height -= height % 2
    data = mujoco.MjData(model)
    renderer = mujoco.Renderer(model, height, width)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
    cam.trackbodyid = plant.body_id
    extent = float(np.ptp(run.pos_ref, axis=0).max()) if run.n > 1 else 1.0
    arm = float(np.max(np.linalg.norm([r.position_m for r in plant.rotors], axis=1)))
    cam.distance = max(1.5, 0.9 * extent, 10 * arm)
    cam.elevation = -25.0
    cam.azimuth = 135.0

    t = run.t
    duration = float(t[-1] - t[0])
    n_frames = max(2, int(round(min(duration, max_seconds) * fps)))
    times = np.linspace(t[0], t[-1], n_frames)
    ks = np.clip(np.searchsorted(t, times), 0, run.n - 1)
    nq, nv = model.nq, model.nv
    state = run.state
    ref, _ = _decimate(run.pos_ref)
    trail, trail_k = _decimate(run.pos)
    enc = _Encoder(out, width, height, fps)
    try:
        for k in ks:
            data.qpos[:] = state[k, :nq]
            if model.na:
                data.act[:] = state[k, nq + nv : nq + nv + model.na]
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera=cam)
            # Shadows and reflections cost 5x the frame time on a software GL (llvmpipe); a flight video needs neither.
            renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
            renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
            _add_path(renderer.scene, ref, _REF_RGBA, 2.0)
            j = int(np.searchsorted(trail_k, k, side="right"))
            _add_path(renderer.scene, np.vstack([trail[:j], state[k, :3]]), _TRAIL_RGBA, 2.0)
            enc.write(renderer.render())
    finally:
        enc.close()
        renderer.close()
    return out


def main(argv: list[str] | None = None) -> int:
    """``python -m quadmj.viz.video RUN_DIR OUT.mp4 [--fps N] [--seconds S] [--size WxH]``; typed errors exit 2."""
    import argparse

    p = argparse.ArgumentParser(prog="python -m quadmj.viz.video", description="render a run to MP4")
    p.add_argument("run_dir")
    p.add_argument("out")
    p.add_argument("--fps", type=int, default=25)
    p.add_argument("--seconds", type=float, default=12.0, help="longest video [s]; longer flights are time-lapsed")
    p.add_argument("--size", default="640x360", help="frame size WxH [px]")
    a = p.parse_args(argv)
    try:
        w, h = (int(v) for v in a.size.lower().split("x"))
    except ValueError:
        print(f"quadmj: error: --size must be WxH, got {a.size!r}", file=sys.stderr)
        return 2
    try:
        write_video(a.run_dir, a.out, fps=a.fps, width=w, height=h, max_seconds=a.seconds)
    except QuadmjError as exc:
        print(f"quadmj: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
