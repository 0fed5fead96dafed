"""The fuel-optimal follower (the oracle): the whole lead trajectory known in advance, VT-Micro fuel
minimised under the env's rules (``problem``), solved per event with CasADi/IPOPT
(``casadi_solver``) or for all events at once with torch (``torch_solver``), both driven by ``solve``;
``trajectories`` is the file ``evaluate.py oracle=<dir>`` reads. The command is
``python -m eco_torchrl.oracle`` (``apps/oracle.py``)."""
