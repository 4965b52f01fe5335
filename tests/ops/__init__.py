"""Operations tests: the README's install-and-demo command, several vehicles, restart after a crash."""
