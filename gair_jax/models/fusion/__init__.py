"""Fusion stages: per-agent BEV features in their own frames -> one fused ego-frame BEV map."""
