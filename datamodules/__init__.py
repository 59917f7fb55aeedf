"""Datasets and LightningDataModules: BOP file I/O and the synthetic sphere benchmark."""
