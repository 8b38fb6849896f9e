"""Sub-commands of the ``follow`` command line, one module each."""
