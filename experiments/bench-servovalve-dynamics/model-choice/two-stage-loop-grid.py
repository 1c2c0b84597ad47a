# Linearised MODEL.md 1.3 loop on the bench valve (d_s = 16 mm, no load, dp_v = (p_S - p_T)/2).
# Grid of stable starts against the 25 % sweep, and the fitted loop at 3 and 5 MPa. Pure Python.
import cmath, math
J=5e-6;k_i=1.14;k_s=12400;l_s=0.0127;d_d=2.5e-3;l_h=0.019;m_s=0.0252;d_s=0.016;dp=1.5e6
A_s=math.pi*d_s**2/4;A_d=math.pi*d_d**2/4
f=[5,20,50,81.3,107.4,142,187.7,248,327.8,433,572.5,756.6,1000.]
meas_db=[-0.02,0.07,0.35,0.84,1.39,1.34,-1.6,-7.68,-14.6,-21.7,-28.7,-35.8,-42.9]
meas_ph=[-6.25,-13.7,-28,-49.6,-69.1,-102,-147,-183.5,-207.4,-224.7,-237.4,-246.9,-254.9]
def pm(a,b):
    r=[0]*(len(a)+len(b)-1)
    for i,x in enumerate(a):
        for j,y in enumerate(b): r[i+j]+=x*y
    return r
def ev(p,s): 
    v=0
    for c in p: v=v*s+c
    return v
def roots(p):
    n=len(p)-1;a=[c/p[0] for c in p]
    z=[(0.4+0.9j)**k*1e3 for k in range(n)]
    for it in range(2000):
        z=[zi-ev(a,zi)/math.prod([zi-zj for j,zj in enumerate(z) if j!=i]) for i,zi in enumerate(z)]
    return z
def model(c_phi,chi,k_phi,xi,c_s):
    K_phi=k_s*l_s**2+chi*A_d*l_h*k_phi
    K_x=k_s+0.72/math.sqrt(xi)*math.pi*d_s*dp
    G=k_phi*A_s-k_s*l_s
    den=pm([J,c_phi,K_phi],[m_s,c_s,K_x]); den[-1]+=k_s*l_s*G
    return den,k_i*G
def hurwitz(d):
    a0,a1,a2,a3,a4=d
    return all(x>0 for x in d) and a1*a2-a0*a3>0 and a3*(a1*a2-a0*a3)-a1*a1*a4>0
def resp(p):
    den,num=model(*p);H0=num/den[-1]
    H=[num/ev(den,2j*math.pi*fi)/H0 for fi in f]
    db=[20*math.log10(abs(h)) for h in H]
    ph=[];prev=0
    for h in H:
        a=math.degrees(cmath.phase(h))
        while a-prev>180: a-=360
        while a-prev<-180: a+=360
        ph.append(a);prev=a
    return H0,den,db,ph
def show(p):
    H0,den,db,ph=resp(p)
    r=roots(den)
    print(p,'k_x=%.3e'%H0,'stable',hurwitz(den));print(' poles Hz/zeta',[(round(abs(x)/2/math.pi,1),round(-x.real/abs(x),3)) for x in r])
    print(' dB',[round(x,2) for x in db]);print(' ph',[round(x,1) for x in ph])
show((1e-2,8.75,1e8,1000,3.32))
best=None
for ic in range(17):
  c_phi=10**(-4+ic/4)
  for ik in range(33):
    k_phi=10**(6+ik/8)
    for xi in [10,100,1000,1e4,1e5]:
      for c_s in [3.32,10,30,100,300]:
        K_x=k_s+0.72/math.sqrt(xi)*math.pi*d_s*dp;G=k_phi*A_s-k_s*l_s
        if G<=0: continue
        Kphi=(k_i/2.68e-3-k_s*l_s)*G/K_x
        chi=(Kphi-k_s*l_s**2)/(A_d*l_h*k_phi)
        if chi<=0: continue
        p=(c_phi,chi,k_phi,xi,c_s)
        H0,den,db,ph=resp(p)
        if not hurwitz(den): continue
        cost=sum((x-y)**2 for x,y in zip(db,meas_db))/4+sum(((x-y)/10)**2 for x,y in zip(ph,meas_ph))
        if best is None or cost<best[0]: best=(cost,p)
print(best); show(best[1])
print('---fit')
p=(0.18466097318517596,23.65034736898911,95259196.57020001,21.58697945372616,33.31138725250018)
show(p)
K_x=k_s+0.72/math.sqrt(p[3])*math.pi*d_s*dp; print('k_ff dp 3MPa', K_x-k_s)
dp=2.5e6; show(p); print('k_ff dp 5MPa', 0.72/math.sqrt(p[3])*math.pi*d_s*dp)
print('--- c_s fixed at 3.32: best achievable damping ratio of the slowest pair (gain 2.68 mm/A)')
dp=1.5e6;c_s=3.32;best=None
for ic in range(17):
  c_phi=10**(-4+ic/4)
  for ik in range(33):
    k_phi=10**(6+ik/8)
    for xi in [1,10,100,1000,1e4,1e5,1e6]:
        K_x=k_s+0.72/math.sqrt(xi)*math.pi*d_s*dp;G=k_phi*A_s-k_s*l_s
        if G<=0: continue
        chi=((k_i/2.68e-3-k_s*l_s)*G/K_x-k_s*l_s**2)/(A_d*l_h*k_phi)
        if chi<=0: continue
        r=roots(model(c_phi,chi,k_phi,xi,c_s)[0]); z=min(-x.real/abs(x) for x in r)
        if best is None or z>best[0]: best=(z,(c_phi,chi,k_phi,xi))
print(best)
