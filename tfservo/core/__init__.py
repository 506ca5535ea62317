"""The bottom layer: the value types and the protocols the parts implement (imports nothing of tfservo)."""
