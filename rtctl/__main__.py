import sys

from .cli.main import interrupt_on_stop_signals

interrupt_on_stop_signals()     # as early as possible: a stop during the imports below is "interrupted"

from .cli.main import main  # noqa: E402

sys.exit(main())
