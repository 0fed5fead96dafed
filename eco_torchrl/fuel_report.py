"""python -m eco_torchrl.fuel_report {calibrate,grid}: see eco_torchrl/apps/fuel.py."""

if __name__ == "__main__":
    from .apps.fuel import main

    raise SystemExit(main())
