# CSV metrics under <run dir>/logs/version_N/; image grids saved there as PNG.
kind: csv
