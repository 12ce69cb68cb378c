"""TaskAnchor: a history adapter for vision-language-action policies, and its policy server."""

__version__ = "0.1.0"
