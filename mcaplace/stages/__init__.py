"""The stages: each reads files and writes one output atomically (convert, info, train, match, evaluate, run)."""
