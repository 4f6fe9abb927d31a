"""Offline work: `fleet plan` and `fleet decompose`."""
