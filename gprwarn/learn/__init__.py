"""Learned early warning: damage states, model inputs, the LS-SVM model, its rule, evaluation."""
