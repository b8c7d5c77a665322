"""The ``bail`` command line: ``main`` runs it (bail.cli.main); its options are bail.cli.options,
its commands bail.cli.commands."""

from bail.cli.main import build_parser, main
from bail.cli.options import Parser, given_config, option_of, train_config

__all__ = ["Parser", "build_parser", "given_config", "main", "option_of", "train_config"]
