# The cars behind the controlled car (eco_torchrl/physics/platoon.py, docs/platoon.md):
#   platoon.pattern='av human*5'   five human drivers behind the evaluated model; "av" (the default): the car alone
#   platoon.driver=calibrated_ngsim   their IDM (a conf/idm name or a .yaml path; default ngsim_ga)
# Every default lives in its dataclass (eco_torchrl/params.py: PlatoonParams); this file sets only what differs from it.
