"""ks_cli.demos"""
