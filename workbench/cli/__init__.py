"""The ``workbench`` command line, a thin layer over the library."""

from .signals import install_early as _install_early

_install_early()  # Ctrl-C while Python still imports the command: one line, exit 130
