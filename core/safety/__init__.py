"""The safety layer: the look-ahead check (Eq. 11) and its compiled program, the Interceptor that
replaces a blocked action (Algorithm 2), u's unsafe density (Eq. 13), the shaped reward of safe active
exploration (Eq. 10, 14, 15) and the interception records."""
