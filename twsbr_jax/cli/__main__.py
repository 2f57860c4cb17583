from twsbr_jax.cli import main

if __name__ == "__main__":  # run by Python, not imported (a package walk imports every module)
    raise SystemExit(main())
