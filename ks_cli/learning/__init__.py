"""ks_cli.learning"""
