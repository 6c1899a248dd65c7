"""Learning (paper V-VI): word vectors, samples, training, evaluation, the model registry."""
