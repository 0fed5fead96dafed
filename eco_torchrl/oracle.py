"""python -m eco_torchrl.oracle: see eco_torchrl/apps/oracle.py."""

if __name__ == "__main__":
    from .apps.oracle import main

    main()
