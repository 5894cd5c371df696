"""Motion3DGAN (paper Sec. 3.1): a conditional WGAN-GP over unit SRVFs in the tangent space at the
Karcher mean of the training motions, with an amplitude head, training, generation and evaluation."""
