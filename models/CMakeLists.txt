# Models: network descriptions, the model file, inference engines. No libtorch here.
