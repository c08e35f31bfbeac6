"""Command-line subcommands, one module each; the CLI adds their parsers."""
