"""LLM-Drone: aerial additive manufacturing planned by large language models."""
