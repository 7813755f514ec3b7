"""A MuJoCo twin of the Model T42: a physics-engine world the planner was not built from.

:mod:`t42_env.twin.model` writes the MJCF from :class:`~t42_env.hand.HandParams`;
:mod:`t42_env.twin.backend` runs it behind the :class:`~t42_env.dynamics.Dynamics` protocol
(``backend="mujoco"``). Needs the ``twin`` extra (``pip install -e ".[twin]"``); nothing else in
``t42_env`` imports this package. No Gymnasium here.
"""
