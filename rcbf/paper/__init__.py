"""The paper: its Tables 2 and 3 beside ours, MuJoCo against the linear model, identification of K and tau."""
