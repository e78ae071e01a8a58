"""Click commands, one module per area; each module exposes ``COMMANDS: list[click.Command]``."""
