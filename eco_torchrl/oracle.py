"""python -m eco_torchrl.oracle: see eco_torchrl/apps/oracle.py."""

if __name__ == "__main__":
    from .apps.common import precheck
    from .apps.oracle import main

    precheck("oracle")  # the config validated before Hydra makes a run dir
    main()
