"""VLAS policy model, training, policy_node and the action detokenizer with ruckig smoothing."""
