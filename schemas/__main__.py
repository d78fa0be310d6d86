"""`python -m moral_bench.schemas --write | --check`: schemas/ generated from moral_bench.formats."""

import sys

from moral_bench.formats import main

sys.exit(main())
