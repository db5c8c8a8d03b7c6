# loss = mean over FLUID cells of L_p + w * L_d   (w = 1 is the paper's choice)
w: 1.0
