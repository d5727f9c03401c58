"""The runner: experiments replayed step by step (plan, executor), run folders, report, rerun dashboard."""
