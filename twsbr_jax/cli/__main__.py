from twsbr_jax.cli import main

raise SystemExit(main())
