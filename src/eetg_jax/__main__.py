import sys

from eetg_jax.cli import main

sys.exit(main())
