"""python -m eco_torchrl.sweeps: see eco_torchrl/apps/sweeps.py."""

if __name__ == "__main__":
    from .apps.sweeps import main

    raise SystemExit(main())
