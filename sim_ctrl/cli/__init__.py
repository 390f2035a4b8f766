"""Thin typer commands: parse options, build objects, call one library function, print."""
