"""Adapters from data sources to the plain input model of ``labeler.model``."""
