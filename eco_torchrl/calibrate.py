"""python -m eco_torchrl.calibrate: see eco_torchrl/apps/calibrate.py."""

if __name__ == "__main__":
    from .apps.calibrate import main

    raise SystemExit(main())
