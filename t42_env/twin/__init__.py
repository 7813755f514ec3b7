"""A MuJoCo twin of the Model T42: a physics-engine world the planner was not built from.

* :mod:`t42_env.twin.model` writes the MJCF from :class:`~t42_env.hand.HandParams` (plus the
  engine-only :class:`~t42_env.twin.model.TwinParams`); it does not import MuJoCo.
* :mod:`t42_env.twin.backend` runs it behind the :class:`~t42_env.dynamics.Dynamics` protocol
  (``backend="mujoco"``, :func:`~t42_env.twin.backend.make_mujoco_dynamics`).
* :mod:`t42_env.twin.checks`: cross-checks against the energy model (tests, ``t42 twin-gap``).
* :mod:`t42_env.twin.fidelity`: replays recorded motion windows (``t42 fidelity --twin``).

Needs the ``twin`` extra (``pip install -e ".[twin]"``, part of ``.[all]``); nothing else in
``t42_env`` imports this package, and nothing here imports Gymnasium.
"""
