"""Viewers and figures of quadmj flights; they read run logs and live streams and never drive the physics.

Modules (heavy dependencies — viser, rerun, matplotlib — are imported inside them, not here):

- :mod:`viz.scene`: MJCF geoms → triangle meshes and rotors of any airframe (both viewers use it);
- :mod:`viz.viser_app`: ``ViserObserver`` (live browser viewer) and ``replay(run_dir, ...)``;
- :mod:`viz.rerun_rec`: ``write_rrd(run_dir)`` (headless ``flight.rrd``) and ``RerunLiveObserver``;
- :mod:`viz.figures`: ``report(run_dir, video=False)``, the seed paper's figures for one run;
- :mod:`viz.video`: a short MP4 from MuJoCo's offscreen renderer;
- :mod:`viz.rundir`: reading a run directory for all of the above;
- :mod:`viz.bench`: viewer and recording overhead for ``quadmj bench``;
- :mod:`viz.commands`: the ``quadmj view`` and ``quadmj report`` subcommands.

The core package ``quadmj`` never imports ``viz``; ``viz`` imports ``quadmj``.
"""

from __future__ import annotations

__all__: list[str] = []
