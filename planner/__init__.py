"""VLM client, backends, prompts, plan validation, VQA."""
