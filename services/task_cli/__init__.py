"""The ``ibvs`` command: the user's front door to the stack."""
