"""python -m eco_torchrl.sumo {idm,policy} [Hydra overrides on conf/sumo.yaml]

    python -m eco_torchrl.sumo idm data=ngsim [sumo.step_method=both|euler|ballistic]
    python -m eco_torchrl.sumo policy data=ngsim checkpoint=<run dir or .pt> [safety=none]

See ``eco_torchrl.sumo.cosim`` for the scenario and what is compared.
"""

from __future__ import annotations

import sys

USAGE = __doc__.strip().splitlines()[0]


def main(argv: list[str] | None = None) -> int:
    from ..apps import fail

    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0 if argv else 2
    mode, overrides = argv[0], argv[1:]
    if mode not in ("idm", "policy"):
        fail(f"mode: unknown command '{mode}' (choose idm or policy)")
    from . import cosim

    try:
        cosim.sumo_backend()
        cosim.sumo_tool("netconvert")
    except cosim.SumoError as e:
        fail(f"sumo: {e}")
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    from ..config import compose

    try:
        cfg = compose("sumo", overrides + [f"mode={mode}"])
    except (HydraException, OmegaConfBaseException, ValueError) as e:
        key = getattr(e, "full_key", None) or "overrides"
        fail(f"{key}: {str(e).splitlines()[0]}")
    try:
        if mode == "idm":
            cosim.run_idm_check(cfg)
        else:
            cosim.run_policy_check(cfg)
    except cosim.SumoError as e:
        fail(f"sumo: {e}")
    except KeyboardInterrupt:
        print("\n[eco_torchrl.sumo] interrupted: nothing written (a run takes about a minute; start it again)")
        return 130
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
