"""Data: LeRobot datasets -> model batches, openpi-compatible transforms, norm stats, tokeniser.

Modules: lerobot_source (local LeRobot v3.0 datasets, episode selection), policy_base (what policies/
provide), transforms (openpi's input/output chains), normalize (norm stats files, formulas, checks),
running_stats + compute_norm_stats (streamed stats command), tokenizer (+ tiny_tokenizer), augment (JAX
augmentation), loader (deterministic batches, workers, host sharding), observation (batch structure),
config (DataConfig, LoaderConfig). See docs/data.md.
"""
