"""python -m eco_torchrl.reference [<out.md>]: see eco_torchrl/apps/reference.py."""

if __name__ == "__main__":
    from .apps.reference import main

    raise SystemExit(main())
