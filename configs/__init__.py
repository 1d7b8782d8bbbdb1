"""Shipped scenario and training-recipe YAML files (installed as formation_env._configs)."""
