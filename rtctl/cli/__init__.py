"""The command line `rtctl`: the only place with argparse. Each sub-command is a module
of rtctl.cli.commands with register(subparsers).
"""
