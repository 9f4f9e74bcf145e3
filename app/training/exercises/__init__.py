"""Exercises: definitions (schema.py, the shipped library/*.json, instructor uploads in the store),
their objectives and scores (evaluator.py, pure), and the scoring of running sessions
(service.py).  docs/exercises.md describes the file format, the shipped exercises and the rubric."""
