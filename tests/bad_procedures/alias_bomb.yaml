procedure: alias_bomb
lol: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]
b0: &b [*a,*a,*a,*a,*a,*a,*a,*a,*a]
c1: &c [*b,*b,*b,*b,*b,*b,*b,*b,*b]
d2: &d [*c,*c,*c,*c,*c,*c,*c,*c,*c]
e3: &e [*d,*d,*d,*d,*d,*d,*d,*d,*d]
f4: &f [*e,*e,*e,*e,*e,*e,*e,*e,*e]
g5: &g [*f,*f,*f,*f,*f,*f,*f,*f,*f]
h6: &h [*g,*g,*g,*g,*g,*g,*g,*g,*g]
i7: &i [*h,*h,*h,*h,*h,*h,*h,*h,*h]
tree: succeed
