"""The C reference firmware's host side: its robot header (`config`), its native build (`build`),
`tenslab firmware serve` (the firmware behind a pty, on tenslab's plant: serve.py) and the
conformance suite any lab runs against its own firmware (`check`, drivers only).

The firmware itself is in ``firmware/`` at the repository root (a portable C core over one
hardware layer per target); docs/firmware.md tells the whole story.
"""
