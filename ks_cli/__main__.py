from ks_cli.cli import run

run()
