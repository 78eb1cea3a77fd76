"""Training of RL feed-control agents on millenv (RL Zoo-shaped CLI: ``python -m train``)."""
