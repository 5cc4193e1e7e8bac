"""`python -m trainer.cli`: the trainer's commands without the web app."""

import sys

from trainer.cli import main

sys.exit(main())
