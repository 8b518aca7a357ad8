"""The subcommands of ``lunarshape``, one module each, and the only code that orchestrates the
others: argument parsing, progress, publication of the outputs and the pictures."""
