// cupflow_mumps: sequential MUMPS for FreeFEM with the controls cupflow needs.
//
// FreeFEM's own MUMPS_seq plugin fixes MUMPS's controls.  This one takes them
// from the script and keeps the analysis between matrices of one pattern:
//
//   load "cupflow_mumps"
//   set(A, solver = sparsesolver, sym = 1,
//       lparams = [i1, v1, i2, v2, ...],    // ICNTL(i) = v pairs
//       dparams = [j1, w1, ...]);           // CNTL(j) = w pairs
//
// Five lparams indices are not MUMPS controls: [0, 1] keeps the last
// analysis (ordering and symbolic factorisation) and reuses it for the next
// matrix with the same sparsity pattern, as a Newton loop's tangents have;
// [-1, s] sets MUMPS's SYM for a half matrix (2, the default: general
// symmetric with pivoting; 1: LDL^T without pivoting, as FreeFEM's MUMPS_seq
// does, faster, valid when no small pivot appears: check the residual);
// [-2, v] prints MUMPS's statistics (v > 2); [-3, 1] factorises in single
// precision (SMUMPS: half the factors' memory) and refines every solve in
// double, x += S^-1 (b - A x), while the residual at least halves, to
// 1e-14 |b| (a final residual above 1e-8 |b| is a failure); [-4, k] caps
// the refinement at k steps (10).  Useful controls: ICNTL(7) ordering, ICNTL(14) workspace increase
// (%), ICNTL(22) = 1 out-of-core factors, ICNTL(35) = 2 block low-rank
// factorisation with CNTL(7) its dropping tolerance, ICNTL(37) compressed
// contribution blocks, ICNTL(10) iterative refinement steps.
//
// A failure (INFO(1) < 0) is printed and every solution of that matrix is NaN.
//
// Build: ff-c++ cupflow_mumps.cpp -I/usr/include/mumps_seq -l... (see cupflow/plugin.py).

//ff-c++-LIBRARY-dep: mumps_seq blas libseq fc pthread
//ff-c++-cpp-dep:

#include <cmath>
#include <cstdlib>
#include <cstring>
#include <iostream>
#include <vector>
using namespace std;

#include "ff++.hpp"

#include "mumps_seq/mpi.h"
#include "dmumps_c.h"
#include "smumps_c.h"

namespace {

const int kJobInit = -1, kJobEnd = -2, kJobAnalyse = 1, kJobFactor = 2, kJobSolve = 3;
const int kCommWorld = -987654;

inline void call(DMUMPS_STRUC_C *id) { dmumps_c(id); }
inline void call(SMUMPS_STRUC_C *id) { smumps_c(id); }

// One MUMPS instance (double, or single precision: SMUMPS) with its matrix's pattern in
// coordinate form (MUMPS keeps pointers to it; in double the values are FreeFEM's own array,
// read by the factorisation; in single a float copy, af).
template< class S >
struct InstanceT {
  S id;
  vector< int > irn, jcn;
  vector< float > af;
  bool analysed = false;

  explicit InstanceT(int sym) {
    memset(&id, 0, sizeof(id));
    id.job = kJobInit;
    id.par = 1;
    id.sym = sym;
    id.comm_fortran = kCommWorld;
    call(&id);
    // out-of-core files in the work folder (FreeFEM's cwd) unless MUMPS_OOC_TMPDIR says otherwise
    if (!getenv("MUMPS_OOC_TMPDIR")) strcpy(id.ooc_tmpdir, ".");
    strcpy(id.ooc_prefix, "cupflow_ooc_");
  }
  ~InstanceT( ) {
    id.job = kJobEnd;
    call(&id);
  }
  int &icntl(int i) { return id.icntl[i - 1]; }
  auto &cntl(int i) { return id.cntl[i - 1]; }
  bool same_pattern(const vector< int > &r, const vector< int > &c) const { return r == irn && c == jcn; }
};
typedef InstanceT< DMUMPS_STRUC_C > Instance;
typedef InstanceT< SMUMPS_STRUC_C > SInstance;

// Bad parameters are a broken script: say so and stop (FreeFEM would go on after an ErrorExec here).
void refuse(const char *why) {
  cout << "cupflow_mumps: " << why << endl;
  cerr << "cupflow_mumps: " << why << endl;
  exit(1);
}

// The analysis kept for reuse (lparams [0, 1]): at most one per precision, not in use by a
// live solver.
Instance *kept = nullptr;
SInstance *skept = nullptr;
Instance *&keptSlot(Instance *) { return kept; }
SInstance *&keptSlot(SInstance *) { return skept; }

void release_kept( ) {
  delete kept;
  kept = nullptr;
  delete skept;
  skept = nullptr;
}

}    // namespace

class CupflowMumps : public VirtualSolver< int, double > {
 public:
  // kinds of matrix taken: 1 unsymmetric, 2 symmetric, 4 positive, 8 indefinite, 16 sequential
  static const int orTypeSol = 1 | 2 | 4 | 8 | 16;
  typedef HashMatrix< int, double > HMat;
  HMat &A;
  Instance *inst = nullptr;
  SInstance *sinst = nullptr;
  vector< pair< int, long > > icntls;
  vector< pair< int, double > > cntls;
  bool reuse = false;
  bool single = false;    // single-precision factors, double-precision iterative refinement
  int maxRefine = 10;
  bool failed = false;
  int symmode = 2;    // MUMPS SYM for a half matrix: 2 general symmetric, 1 positive definite
  long verb;
  int cs = 0, cn = 0;

  CupflowMumps(HMat &AA, const Data_Sparse_Solver &ds, Stack)
    : VirtualSolver< int, double >(AA.half ? 1 : 0), A(AA), verb(ds.verb) {
    const KN< long > &lp = ds.lparams;
    const KN< double > &dp = ds.dparams;
    if (lp.N( ) % 2 || dp.N( ) % 2) refuse("lparams and dparams are (index, value) pairs");
    for (int k = 0; k + 1 < lp.N( ); k += 2) {
      if (lp[k] == 0)
        reuse = lp[k + 1] != 0;
      else if (lp[k] == -1)
        symmode = lp[k + 1] == 1 ? 1 : 2;
      else if (lp[k] == -2)
        verb = lp[k + 1];
      else if (lp[k] == -3)
        single = lp[k + 1] != 0;
      else if (lp[k] == -4) {
        if (lp[k + 1] < 1 || lp[k + 1] > 100) refuse("the refinement steps must be 1..100");
        maxRefine = int(lp[k + 1]);
      } else if (lp[k] < 1 || lp[k] > 60)
        refuse("an ICNTL index is out of 1..60");
      else
        icntls.push_back(make_pair(int(lp[k]), lp[k + 1]));
    }
    for (int k = 0; k + 1 < dp.N( ); k += 2) {
      if (dp[k] < 1 || dp[k] > 15) refuse("a CNTL index is out of 1..15");
      cntls.push_back(make_pair(int(dp[k]), dp[k + 1]));
    }
  }

  template< class I >
  void retire(I *&in) {
    if (in && reuse && in->analysed) {
      I *&slot = keptSlot(in);
      delete slot;
      slot = in;    // keep the analysis for the next matrix of this pattern
    } else {
      delete in;
    }
    in = nullptr;
  }

  ~CupflowMumps( ) {
    retire(inst);
    retire(sinst);
  }

  template< class I >
  void controls(I &m) {
    m.icntl(1) = 6;                     // errors, always (to the log)
    m.icntl(2) = -1;                    // diagnostics
    m.icntl(3) = verb > 2 ? 6 : -1;    // global information
    m.icntl(4) = verb > 2 ? 2 : 0;
    m.icntl(5) = 0;     // assembled matrix
    m.icntl(18) = 0;    // centralised
    for (auto &c : icntls) m.icntl(c.first) = int(c.second);
    for (auto &c : cntls) m.cntl(c.first) = c.second;
  }

  // A failed phase is reported and poisons the solutions (NaN) instead of
  // stopping the script: the templates test every solution and cut the load
  // step or record the failure, which an exception here would bypass.
  template< class I >
  bool ok(I *in, const char *what) {
    int info1 = in->id.info[0];
    if (info1 < 0) {
      cout << "cupflow_mumps: " << what << " failed, INFO(1) = " << info1 << ", INFO(2) = " << in->id.info[1] << endl;
      failed = true;
    }
    return !failed;
  }

  template< class I >
  void init(I *&in) {
    int sym = A.half ? symmode : 0;
    vector< int > irn(A.nnz), jcn(A.nnz);
    A.CSR( );
    for (int i = 0; i < A.n; ++i)
      for (int k = A.p[i]; k < A.p[i + 1]; ++k) {
        irn[k] = i + 1;
        jcn[k] = A.j[k] + 1;
      }
    I *&slot = keptSlot(in);
    if (in == nullptr && slot && reuse && slot->id.sym == sym && slot->id.n == A.n && slot->same_pattern(irn, jcn)) {
      in = slot;    // the pattern's analysis is still valid
      slot = nullptr;
    } else {
      if (in == nullptr && (kept || skept)) release_kept( );    // another pattern: free its factors first
      delete in;
      in = new I(sym);
      in->irn.swap(irn);
      in->jcn.swap(jcn);
    }
    in->id.n = A.n;
    in->id.nnz = A.nnz;
    in->id.irn = in->irn.data( );
    in->id.jcn = in->jcn.data( );
  }

  void fac_init( ) {
    ffassert(A.n == A.m);
    failed = false;
    if (single)
      init(sinst);
    else {
      init(inst);
      inst->id.a = A.aij;    // CSR order, as irn and jcn
    }
  }

  template< class I >
  void analyse(I *in) {
    if (in->analysed) {
      if (verb > 1) cout << "cupflow_mumps: analysis reused, n = " << A.n << endl;
      return;
    }
    controls(*in);
    in->id.job = kJobAnalyse;
    call(&in->id);
    in->analysed = ok(in, "analysis");
  }

  void fac_symbolic( ) {
    if (single)
      analyse(sinst);
    else
      analyse(inst);
  }

  template< class I >
  void factor(I *in) {
    controls(*in);
    in->id.job = kJobFactor;
    call(&in->id);
    if (ok(in, "factorisation") && verb > 1)
      cout << "cupflow_mumps: factorised n = " << A.n << ", peak memory " << in->id.infog[21]
           << " MB (INFOG(22)), factor entries " << in->id.infog[28] << (single ? " (single)" : "") << endl;
  }

  void fac_numeric( ) {
    if (failed) return;
    A.CSR( );    // the values may have been reassembled since fac_init
    if (single) {
      sinst->af.assign(A.aij, A.aij + A.nnz);
      sinst->id.a = sinst->af.data( );
      factor(sinst);
    } else {
      inst->id.a = A.aij;
      factor(inst);
    }
  }

  void poison(double *x, int N) {
    for (long k = 0; k < long(N) * A.n; ++k) x[k] = nan("");
  }

  // single: x = S^-1 b in float, then r = b - A x and x += S^-1 r in double until the
  // residual stops falling (at least halving a step) or is below 1e-14 |b|; a final residual
  // above 1e-8 |b| is a failure (NaN), as a failed factorisation
  void refine(double *x, const double *b, int trans) {
    const int n = A.n;
    SMUMPS_STRUC_C &id = sinst->id;
    vector< float > rf(n);
    vector< double > r(b, b + n), Ax(n);
    double nb = 0;
    for (int i = 0; i < n; ++i) nb = max(nb, fabs(b[i]));
    for (int i = 0; i < n; ++i) x[i] = 0.;
    double prev = nb;
    int it = 0;
    for (; it < maxRefine; ++it) {
      for (int i = 0; i < n; ++i) rf[i] = float(r[i]);
      id.nrhs = 1;
      id.lrhs = n;
      id.rhs = rf.data( );
      id.job = kJobSolve;
      call(&id);
      if (!ok(sinst, "solve")) return poison(x, 1);
      for (int i = 0; i < n; ++i) x[i] += double(rf[i]);
      fill(Ax.begin( ), Ax.end( ), 0.);
      A.addMatMul(x, Ax.data( ), trans != 0);
      double nr = 0;
      for (int i = 0; i < n; ++i) {
        r[i] = b[i] - Ax[i];
        nr = max(nr, fabs(r[i]));
      }
      if (verb > 1) cout << "cupflow_mumps: refinement " << it << " |r|/|b| " << nr / max(nb, 1e-300) << endl;
      if (nr <= 1e-14 * nb || nr > 0.5 * prev) {
        prev = min(prev, nr);
        break;
      }
      prev = nr;
    }
    if (!(prev <= 1e-8 * nb) && nb > 0) {
      cout << "cupflow_mumps: single-precision refinement stalled at |r|/|b| = " << prev / nb << endl;
      poison(x, 1);
    }
  }

  void dosolver(double *x, double *b, int N, int trans) {
    if (failed) return poison(x, N);
    if (single) {
      sinst->icntl(9) = trans == 0;
      for (int c = 0; c < N; ++c) refine(x + long(c) * A.n, b + long(c) * A.n, trans);
      return;
    }
    DMUMPS_STRUC_C &id = inst->id;
    inst->icntl(9) = trans == 0;
    id.nrhs = N;
    id.lrhs = id.n;
    for (long k = 0; k < long(N) * id.n; ++k) x[k] = b[k];
    id.rhs = x;
    id.job = kJobSolve;
    dmumps_c(&id);
    if (!ok(inst, "solve")) poison(x, N);
  }

  void UpdateState( ) {
    if (A.GetReDoNumerics( )) cn++;
    if (A.GetReDoSymbolic( )) cs++;
    this->ChangeCodeState(A.n, cs, cn);
  }
};

struct SeqMpi {
  SeqMpi( ) {
    int argc = 0;
    char **argv = 0;
    MPI_Init(&argc, &argv);
  }
  ~SeqMpi( ) {
    release_kept( );
    MPI_Finalize( );
  }
};
static SeqMpi seq_mpi;

static void Load_Init( ) {
  addsolver< CupflowMumps >("CUPFLOWMUMPS", 60, 3);    // sparsesolver, symmetric or not
  setptrstring(def_solver, "CUPFLOWMUMPS");
}
LOADFUNC(Load_Init)
