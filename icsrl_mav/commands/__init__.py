"""One module per ``icsrl`` sub-command; see ``icsrl_mav/cli.py``."""
