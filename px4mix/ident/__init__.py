"""Identification of the attitude dynamics from logs (issue 16): data, models, validation, physics, report.

``px4mix.ident.run.identify`` is the entry point; ``px4mix ident`` (px4mix/commands/ident.py) the CLI.
"""
