"""The C reference firmware's host side: its robot header (`config`) and its native build (`build`).

The firmware itself is in ``firmware/`` at the repository root (a portable C core over one
hardware layer per target, docs in firmware/README.md).
"""
