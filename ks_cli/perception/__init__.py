"""ks_cli.perception"""
