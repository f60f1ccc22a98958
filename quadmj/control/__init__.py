"""The control role: Riccati solvers, the TVLQR tracking controller and its compiled law, the gain window.

Owns: :mod:`~quadmj.control.weights` (Bryson's rule), :mod:`~quadmj.control.riccati` (the discrete backward
recursion and the continuous Riccati ODE of the seed, the DARE, the integral augmentation),
:mod:`~quadmj.control.tracking` (the runtime :class:`~quadmj.control.tracking.TrackingController`, its compiled law
and the loop's ``CtrlPack``), :mod:`~quadmj.control.gain_window` (the receding-horizon gains computed ahead of the
vehicle), :mod:`~quadmj.control.relaxed_equilibrium` (the relaxed hover after a rotor loss: its equilibrium on
MuJoCo, its margin and refusals), :mod:`~quadmj.control.relaxed_report` (what each loss leaves, for ``quadmj info``)
:mod:`~quadmj.control.relaxed` (the spin-frame LQR that holds it and the controller that flies it; it
re-exports the equilibrium's and the report's names) and :mod:`~quadmj.control.relaxed_kernel` (that controller's
compiled step).

May import: :mod:`quadmj.reference`, :mod:`quadmj.plant` (its linearization included) and below
(:mod:`quadmj.config`, :mod:`quadmj.errors`). Never :mod:`quadmj.flight`, :mod:`quadmj.estimation`, the CLI.
"""
