"""Offline tools that make the block detector: a dataset rendered by the sim (dataset.py) and
YOLO trained on it (train.py). Nothing at run time imports them."""
