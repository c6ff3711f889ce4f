"""The paper's figures."""

def write_double_gyre_figures(out, flow, smart, naive, episodes_csv, cfg):
    pass
