"""Tracking evaluation: OTB one-pass-evaluation metrics, dataset loaders, runner, plots."""
