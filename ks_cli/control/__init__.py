"""ks_cli.control"""
