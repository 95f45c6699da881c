"""The `studio` command line: one module per verb, the dispatcher in :mod:`studio.commands.main`."""
