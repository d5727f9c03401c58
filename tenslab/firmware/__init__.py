"""The host side of tenslab's reference firmware (firmware/ at the repository root): its build,
`tenslab firmware serve` (the firmware behind a pty, on tenslab's plant) and the conformance
suite any lab runs against its own firmware (check.py). docs/firmware.md tells the whole story."""
