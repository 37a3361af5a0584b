"""Pedestrian datasets: ETH/UCY in its two published formats (SR-LSTM / GATraj and Social-GAN)."""
