# loss = mean over FLUID cells of L_p + w * L_d   (w = 1 is the paper's choice)
w: 1.0
normalize: none   # none (the paper: a mean over cells) or frame (each frame's L_p and L_d over its own mean p^2 and d_hat^2)
w_v: 0.0          # weight of the volume term: each frame's (summed residual)^2 / its cells (0 = the paper)
