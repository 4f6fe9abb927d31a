"""The coordinator: coverage and completion books, its pure policy, the run record, its process."""
