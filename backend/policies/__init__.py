"""The policy registry: trained policies, their checkpoints and evaluations."""
