"""A module that ends the process that imports it, as a hostile env module may."""

import sys

sys.exit(3)
