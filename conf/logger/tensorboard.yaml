# TensorBoard (needs `pip install tensorboard`): scalars and image grids under <run dir>/logs/.
kind: tensorboard
