"""``python -m jaxcross.zoo ZOO``: check a zoo and print a one-line summary per model."""

import sys

from jaxcross.zoo.cli import main

sys.exit(main())
