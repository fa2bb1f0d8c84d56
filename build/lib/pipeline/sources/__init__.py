"""Dataset sources: each turns some raw material into window samples (INTERFACES.md)."""
