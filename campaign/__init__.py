"""Campaigns as data: a manifest (:mod:`campaign.manifest`) and one runner
(:mod:`campaign.runner`) for every results folder that trains many groups over many
sessions. ``python -m campaign --help``."""
