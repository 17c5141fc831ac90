"""The Typer command-line interface: one thin function per command over the library API."""
