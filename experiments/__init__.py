"""One script per table or figure of the paper; each exposes ``run(cfg, out_dir)``."""
