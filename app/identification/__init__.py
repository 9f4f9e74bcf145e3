"""Identification as a service: trial uploads and their store, stored models, identification jobs in worker processes, and their REST routes."""
