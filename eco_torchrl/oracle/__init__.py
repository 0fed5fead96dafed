"""The fuel-optimal follower (the oracle): the whole lead trajectory known in advance, VT-Micro fuel
minimised under the env's rules (``problem``), solved per event with CasADi/IPOPT
(``casadi_solver``) or for all events at once with torch (``torch_solver``); ``run`` is
``python -m eco_torchrl.oracle``, ``trajectories`` the file ``evaluate.py oracle=<dir>`` reads."""
