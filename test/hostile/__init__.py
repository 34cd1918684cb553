"""Hostile bags, made by code at test time (never committed as binaries): see corpus.py."""
